"""Vibration metrics against closed forms: tones of known amplitude, exact moments, Welch."""
from __future__ import annotations

import os

import numpy as np
import pytest
import scipy.signal

from analysis import vibration
from analysis.vibration import (
    RunningMoments,
    WelchAccumulator,
    defect_lines,
    velocity_rms,
    vibration_metrics,
    vibration_metrics_array,
    zone,
)
from rigsim.errors import AnalysisError

FS = 25_600.0
COMPILED = vibration._kernels


@pytest.fixture(params=["compiled", "numpy"])
def pass_kind(request, monkeypatch):
    """Run a test through the compiled kernel (analysis/_kernels.cpp) and through numpy alone."""
    if request.param == "compiled":
        if COMPILED is None:
            pytest.skip("analysis._kernels is not built in this install")
        monkeypatch.setattr(vibration, "_kernels", COMPILED)
    else:
        monkeypatch.setattr(vibration, "_kernels", None)
    return request.param


def tones(duration_s: float = 20.0, t_first_s: float = 3.0, seed: int = 0):
    """Offset + 1x at 5000 rpm + a ball-pass tone + white noise, with known statistics."""
    rng = np.random.default_rng(seed)
    t = t_first_s + np.arange(int(duration_s * FS)) / FS
    f_1x = 5000.0 / 60.0
    x = (5.0 + 0.3 * np.cos(2 * np.pi * f_1x * t + 0.7) + 0.05 * np.sin(2 * np.pi * 616.7 * t)
         + 0.1 * rng.standard_normal(t.size))
    return t, x


def test_moments_are_exact_across_chunks_and_a_large_offset():
    rng = np.random.default_rng(1)
    x = 1e4 + rng.standard_normal(1_000_003)         # an offset that would ruin sum-of-squares
    m = RunningMoments()
    for i in range(0, x.size, 65_536):
        m.update(x[i:i + 65_536])
    assert m.rms == pytest.approx(np.std(x), rel=1e-12)
    assert m.mean == pytest.approx(np.mean(x), rel=1e-14)
    assert m.peak_to_peak == np.ptp(x)


def test_welch_in_chunks_equals_scipy_welch():
    _, x = tones(5.0)
    acc = WelchAccumulator(FS, 4096)
    for i in range(0, x.size, 10_007):                 # chunks not aligned with segments
        acc.update(x[i:i + 10_007])
    f, G = acc.psd()
    f_ref, G_ref = scipy.signal.welch(x, FS, nperseg=4096)
    assert np.array_equal(f, f_ref)
    assert np.max(np.abs(G - G_ref)) < 1e-12 * G_ref.max()
    # without overlap (long records), and a float32 record transformed in single precision
    acc = WelchAccumulator(FS, 4096, overlap=0.0)
    for i in range(0, x.size, 10_007):
        acc.update(x[i:i + 10_007].astype(np.float32))
    _, G0 = acc.psd()
    _, G0_ref = scipy.signal.welch(x.astype(np.float32).astype(np.float64), FS, nperseg=4096,
                                   noverlap=0)
    assert np.max(np.abs(G0 - G0_ref)) < 1e-5 * G0_ref.max()


def test_rms_peak_to_peak_1x_and_velocity_of_known_tones():
    t, x = tones()
    chunks = (x[i:i + 100_003] for i in range(0, x.size, 100_003))
    r = vibration_metrics(chunks, FS, n_samples=x.size, quantity="acceleration", t_first_s=t[0],
                          speed_rpm=5000.0)
    assert r.rms == pytest.approx(np.std(x), rel=1e-12)
    assert r.peak_to_peak == pytest.approx(np.ptp(x), rel=1e-12)
    assert r.peak_to_peak != pytest.approx(2 * np.sqrt(2) * r.rms, rel=0.05)  # a true p-p
    assert r.one_x_amplitude == pytest.approx(0.3, rel=0.01)
    assert r.one_x_phase_deg == pytest.approx(np.degrees(0.7), abs=0.5)
    # velocity: both tones and the white noise (density 2 sigma^2 / fs) in 10-1000 Hz
    f = np.arange(10.0, 1000.0, 0.01)
    noise = 2 * 0.1 ** 2 / FS * np.sum(1 / (2 * np.pi * f) ** 2) * 0.01
    expected = np.sqrt((0.3 / (2 * np.pi * 5000 / 60)) ** 2 / 2 + (0.05 / (2 * np.pi * 616.7)) ** 2 / 2
                       + noise)
    assert r.velocity_rms_m_per_s == pytest.approx(expected, rel=0.01)
    assert r.velocity_zone is None


def test_velocity_band_excludes_what_lies_outside():
    t = np.arange(int(10 * FS)) / FS
    a = 2.0 * np.sin(2 * np.pi * 5.0 * t) + 1.0 * np.sin(2 * np.pi * 3000.0 * t)  # both outside
    inside = 0.5 * np.sin(2 * np.pi * 160.0 * t)
    r = vibration_metrics_array(a + inside, FS, quantity="acceleration")
    assert r.velocity_rms_m_per_s == pytest.approx(0.5 / (2 * np.pi * 160) / np.sqrt(2), rel=0.02)
    f, G = scipy.signal.welch(inside, FS, nperseg=8192)
    assert velocity_rms(f, G) == pytest.approx(0.5 / (2 * np.pi * 160) / np.sqrt(2), rel=0.01)


def test_zones_and_displacement_has_no_velocity():
    assert [zone(v, (0.71e-3, 1.8e-3, 4.5e-3)) for v in (0.5e-3, 1e-3, 2e-3, 5e-3)] == list("ABCD")
    with pytest.raises(AnalysisError, match="increase"):
        zone(1e-3, (2e-3, 1e-3, 3e-3))
    _, x = tones(2.0)
    r = vibration_metrics_array(1e-6 * x, FS, quantity="displacement",
                                zone_boundaries_m_per_s=(1e-3, 2e-3, 3e-3))
    assert r.velocity_rms_m_per_s is None and r.one_x_amplitude is None
    r = vibration_metrics_array(x, FS, quantity="acceleration", zone_boundaries_m_per_s=(1e-4, 2e-4, 1e-3))
    assert r.velocity_zone == "C"


def test_short_record_is_a_clear_error():
    with pytest.raises(AnalysisError, match="nothing to analyse"):
        vibration_metrics_array(np.ones(1), FS, quantity="displacement")


def test_defect_lines_from_the_bearing_model():
    """B7007C at 5000 rpm, PHYSICS-NOTES.md: FTF 36.27, BPFO 616.7, BPFI 800.0, BSF 305.8 Hz."""
    pytest.importorskip("rigsim.bearing")
    lines, why = defect_lines("B7007C", 5000.0)
    assert why is None, why
    assert lines["shaft_Hz"] == pytest.approx(83.33, rel=1e-3)
    assert lines["cage_Hz"] == pytest.approx(36.27, rel=2e-3)
    assert lines["bpfo_Hz"] == pytest.approx(616.7, rel=2e-3)
    assert lines["bpfi_Hz"] == pytest.approx(800.0, rel=2e-3)
    assert lines["bsf_Hz"] == pytest.approx(305.8, rel=3e-3)
    assert defect_lines("B7007C", 0.0)[0] is None


def test_memory_does_not_grow_with_the_record():
    """Peak traced memory of a 4x longer stream stays that of the short one (chunks of 2^18)."""
    import tracemalloc

    def stream(n_chunks: int):
        rng = np.random.default_rng(0)
        for _ in range(n_chunks):
            yield rng.standard_normal(1 << 18).astype(np.float32)

    peaks = []
    for n_chunks in (8, 32):
        tracemalloc.start()
        r = vibration_metrics(stream(n_chunks), FS, n_samples=n_chunks << 18,
                              quantity="acceleration", speed_rpm=5000.0)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert r.n_samples == n_chunks << 18
    assert peaks[1] < 1.2 * peaks[0]
    assert peaks[1] < 60e6          # a few chunk-sized buffers, whatever the record length


def _reference_metrics(x64: np.ndarray, fs: float, nperseg: int, noverlap: int, f_1x: float,
                       t_first_s: float):
    """Everything in float64 and in one piece: numpy moments, scipy's Welch, a direct 1x sum."""
    f, G = scipy.signal.welch(x64, fs, nperseg=nperseg, noverlap=noverlap)
    t = t_first_s + np.arange(x64.size) / fs
    phase = np.degrees(np.angle(np.sum((x64 - x64.mean()) * np.exp(-2j * np.pi * f_1x * t))))
    return f, G, phase


@pytest.mark.parametrize("overlap, chunk", [(0.0, 1 << 17), (0.0, 50_001), (0.5, 1 << 17),
                                            (0.5, 77_777)])
def test_float32_record_in_blocks_equals_a_float64_reference(overlap, chunk, pass_kind):
    """The single-precision pass (rows of float32 sums, batched float32 transforms, blocks cut
    across chunk boundaries or passed as views) agrees with float64 numpy/scipy to float32
    accuracy, including a large offset, a record that ends inside a row and a segment."""
    rng = np.random.default_rng(3)
    n = 9 * (1 << 17) + 1234 + 77                       # blocks, a partial block, a partial row
    t_first_s = 12.345
    t = t_first_s + np.arange(n) / FS
    f_1x = 5000.0 / 60.0
    x = (2.5 + 0.3 * np.cos(2 * np.pi * f_1x * t + 0.7) + 0.1 * rng.standard_normal(n))
    x32 = x.astype(np.float32)
    x64 = x32.astype(np.float64)                       # the record as stored, exactly
    nperseg = 4096
    chunks = (x32[i:i + chunk] for i in range(0, n, chunk))
    r = vibration_metrics(chunks, FS, n_samples=n, quantity="acceleration", t_first_s=t_first_s,
                          speed_rpm=5000.0, nperseg=nperseg, overlap=overlap)
    f_ref, G_ref, phase_ref = _reference_metrics(x64, FS, nperseg, int(nperseg * overlap), f_1x,
                                                 t_first_s)
    assert r.n_samples == n
    assert r.mean == pytest.approx(np.mean(x64), rel=1e-7)
    assert r.rms == pytest.approx(np.std(x64), rel=1e-6)
    assert r.peak_to_peak == np.ptp(x64)               # min and max are exact
    assert np.array_equal(r.frequencies_Hz, f_ref)
    assert np.max(np.abs(r.psd - G_ref)) < 1e-5 * G_ref.max()
    inside = (f_ref >= 10) & (f_ref <= 1000)
    assert np.max(np.abs(r.psd[inside] - G_ref[inside]) / G_ref[inside]) < 1e-3
    assert r.velocity_rms_m_per_s == pytest.approx(velocity_rms(f_ref, G_ref), rel=1e-5)
    assert r.one_x_phase_deg == pytest.approx(phase_ref, abs=1e-4)


def test_float64_record_keeps_double_precision_through_the_blocks():
    """A float64 record goes through the same block pass in double precision: moments to 1e-12
    and the 1x phase of the direct sum to 1e-9 degrees, with chunks cut at odd places."""
    rng = np.random.default_rng(4)
    n = 3 * (1 << 17) + 5
    t = 0.5 + np.arange(n) / FS
    x = 1e3 + np.sin(2 * np.pi * 83.0 * t + 1.1) + 0.01 * rng.standard_normal(n)
    chunks = (x[i:i + 99_991] for i in range(0, n, 99_991))
    r = vibration_metrics(chunks, FS, n_samples=n, quantity="displacement", t_first_s=0.5,
                          speed_rpm=60 * 83.0, nperseg=2048)
    _, _, phase_ref = _reference_metrics(x, FS, 2048, 1024, 83.0, 0.5)
    assert r.rms == pytest.approx(np.std(x), rel=1e-12)
    assert r.mean == pytest.approx(np.mean(x), rel=1e-14)
    assert r.one_x_phase_deg == pytest.approx(phase_ref, abs=1e-9)
    assert r.one_x_phase_deg == pytest.approx(np.degrees(1.1) - 90.0, abs=0.1)   # sin = cos - 90


def test_session_signals_analysed_in_threads_equal_each_signal_alone(tmp_path, pass_kind):
    """analyze_session runs a vibration run's signals in threads: each signal's metrics equal
    vibration_metrics of that signal read whole, in the store's order, and progress is
    reported from the calling thread only, ending at 1."""
    import threading

    from analysis.session import AnalysisSettings, analyze_session
    from daq.store import SessionWriter, SignalSpec, open_session

    rng = np.random.default_rng(5)
    n = 3 * (1 << 17) + 999
    t = np.arange(n) / FS
    data = {"acc_a": (0.8 * np.cos(2 * np.pi * 83.33 * t) + 0.2 * rng.standard_normal(n)),
            "disp_b": 1e-6 * (np.sin(2 * np.pi * 83.33 * t) + 0.1 * rng.standard_normal(n)),
            "acc_c": (0.5 * np.cos(2 * np.pi * 616.7 * t) + 0.2 * rng.standard_normal(n))}
    specs = [SignalSpec("acc_a", "acceleration", "m/s^2", FS),
             SignalSpec("disp_b", "displacement", "m", FS),
             SignalSpec("acc_c", "acceleration", "m/s^2", FS)]
    path = tmp_path / "vib.h5"
    with SessionWriter.create(path, rig={"name": "test"}) as w:
        run = w.begin_run("vibration", specs, t_start_s=0.0, speed_rpm=5000.0)
        for a in range(0, n, 100_000):
            run.append_many({k: v[a:a + 100_000].astype(np.float32) for k, v in data.items()})
        run.end(t_end_s=n / FS)
    calls = []

    def progress(fraction: float, message: str) -> None:
        calls.append((fraction, threading.current_thread() is threading.main_thread()))

    result = analyze_session(path, AnalysisSettings(), callback=progress)
    vib = result.runs[0].vibration
    with open_session(path) as session:
        signals = session.runs[0].signals
        assert list(vib) == list(signals)                # the store's order, not the threads'
        stored = {name: (signals[name][:], signals[name].t_first_s) for name in data}
    for name, (x, t_first_s) in stored.items():
        assert x.dtype == np.float32 and x.size == n
        alone = vibration_metrics_array(x, FS, quantity=vib[name].role, speed_rpm=5000.0,
                                        t_first_s=t_first_s)
        got = vib[name].metrics
        assert got.rms == alone.rms and got.peak_to_peak == alone.peak_to_peak
        assert np.array_equal(got.psd, alone.psd)
        assert got.one_x_phase_deg == alone.one_x_phase_deg
        assert got.velocity_rms_m_per_s == alone.velocity_rms_m_per_s
    assert all(main for _, main in calls) and calls[-1][0] == 1.0
    fractions = [f for f, _ in calls]
    assert fractions == sorted(fractions)


def test_the_install_built_the_compiled_kernel():
    """CI sets BEARING_RIG_REQUIRE_KERNEL=1: there the kernel must have been built by the
    install (setup.py marks it optional, so a failed build would otherwise pass unnoticed)."""
    if os.environ.get("BEARING_RIG_REQUIRE_KERNEL", "") in ("", "0"):
        pytest.skip("BEARING_RIG_REQUIRE_KERNEL not set")
    assert COMPILED is not None, "analysis._kernels was not built by the install"


def _record(n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    return (1.5e-3 + 2e-6 * np.cos(2 * np.pi * 83.33 * t + 0.3) + 3e-7 * rng.standard_normal(n)
            ).astype(np.float32)                       # a probe's gap: offset >> vibration


@pytest.mark.skipif(COMPILED is None, reason="analysis._kernels is not built in this install")
def test_compiled_pass_equals_the_numpy_pass(monkeypatch):
    """Same record, chunks cut at odd places, through both passes: moments and 1x to float32
    rounding of the row sums, min and max exactly, the PSD to 1e-6 of its peak."""
    x = _record(5 * (1 << 17) + 4096 * 7 + 333)
    chunk = 123_457

    def metrics():
        return vibration_metrics((x[i:i + chunk] for i in range(0, x.size, chunk)), FS,
                                 n_samples=x.size, quantity="acceleration", speed_rpm=5000.0,
                                 nperseg=4096, overlap=0.0)

    compiled = metrics()
    monkeypatch.setattr(vibration, "_kernels", None)
    plain = metrics()
    assert compiled.n_samples == plain.n_samples == x.size
    assert compiled.peak_to_peak == plain.peak_to_peak == np.ptp(x.astype(np.float64))
    assert compiled.mean == pytest.approx(plain.mean, rel=1e-9)
    assert compiled.rms == pytest.approx(plain.rms, rel=1e-6)
    assert np.max(np.abs(compiled.psd - plain.psd)) < 1e-6 * plain.psd.max()
    assert compiled.velocity_rms_m_per_s == pytest.approx(plain.velocity_rms_m_per_s, rel=1e-6)
    assert compiled.one_x_amplitude == pytest.approx(plain.one_x_amplitude, rel=1e-6)
    assert compiled.one_x_phase_deg == pytest.approx(plain.one_x_phase_deg, abs=1e-4)


def test_the_pass_leaves_the_callers_chunks_alone(pass_kind):
    x = _record(4 * (1 << 19) + 1000)
    chunks = [x[i:i + (1 << 19)].copy() for i in range(0, x.size, 1 << 19)]
    vibration_metrics(iter(chunks), FS, n_samples=x.size, quantity="displacement",
                      speed_rpm=5000.0)
    assert all(np.array_equal(c, x[i << 19:(i + 1) << 19]) for i, c in enumerate(chunks))


def test_a_nan_sample_makes_rms_and_peak_to_peak_nan(pass_kind):
    """As numpy's reductions: a NaN in the record is not skipped silently."""
    x = _record(2 * (1 << 19))
    x[700_001] = np.nan
    r = vibration_metrics_array(x, FS, quantity="displacement", speed_rpm=5000.0)
    assert np.isnan(r.rms) and np.isnan(r.peak_to_peak)


def _welch_block_inputs(n_seg: int, N: int = 1024, seed: int = 7):
    """A float32 record of ``n_seg`` segments, the 3-row table (ones, cos, -sin of the 1x within
    a row) with the rows' start phasors, and a Welch accumulator of N-point segments."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_seg * N) / FS
    x = (2.0 + 0.5 * np.cos(2 * np.pi * 1000.0 * t) + rng.standard_normal(t.size)).astype(np.float32)
    demod = vibration.Demodulator(83.3, FS, 0.0)
    table = np.ascontiguousarray(np.vstack([np.ones(128), demod.table(np.float64).T]),
                                 dtype=np.float32)
    return x, table, demod.row_phasors(x.size // 128), WelchAccumulator(FS, N, overlap=0.0)


@pytest.mark.skipif(COMPILED is None, reason="analysis._kernels is not built in this install")
@pytest.mark.parametrize("lanes", [4, 8])
@pytest.mark.parametrize("n_seg", [1, 3, 4, 9])   # whole and partial groups of four, a power flush
def test_the_compiled_welch_block_against_float64(lanes, n_seg):
    """The kernel's sums, moments, 1x sum and Welch power against the same quantities in float64
    (scipy.signal.welch for the power), in the SSE lanes (4, any x86-64) and the AVX2 lanes (8,
    where the CPU has it): they differ only by float32 rounding."""
    x, table, phasors, welch = _welch_block_inputs(n_seg)
    N = welch.nperseg
    total = np.zeros(N // 2 + 1)
    try:
        sum_d, sum_d2, lo, hi, one_x = COMPILED.welch_block(
            x, 1.5, table, welch.window.astype(np.float32), welch._mean_packed, total, phasors,
            lanes)
    except ValueError as exc:
        if "AVX2" not in str(exc):
            raise
        pytest.skip(str(exc))                # 8 lanes on a CPU without AVX2
    d = x.astype(np.float64) - 1.5
    assert abs(sum_d - np.sum(d)) < 1e-6 * np.abs(d).sum()
    assert sum_d2 == pytest.approx(np.sum(d ** 2), rel=1e-6)
    assert (lo, hi) == (x.min(), x.max())
    k = np.arange(x.size)
    expected_one_x = np.sum(d * np.exp(-2j * np.pi * 83.3 * k / FS))
    assert abs(one_x - expected_one_x) < 1e-6 * np.abs(d).sum()
    _, G = scipy.signal.welch(x.astype(np.float64), FS, window="hann", nperseg=N, noverlap=0,
                              detrend="constant", scaling="density")
    scale = 1.0 / (FS * np.sum(welch.window ** 2))
    power = total / n_seg * scale
    power[1:-1] *= 2.0
    assert np.abs(power - G).max() < 1e-5 * G.max()


@pytest.mark.skipif(COMPILED is None, reason="analysis._kernels is not built in this install")
def test_the_kernel_refuses_inconsistent_arguments():
    """Sizes are checked before any memory is touched: a wrong call is an exception."""
    k = COMPILED
    x, table, phasors, welch = _welch_block_inputs(2)
    window, mean, total = welch.window.astype(np.float32), welch._mean_packed, np.zeros(513)
    ones = table[:1].copy()
    assert k.welch_block(x, 0.0, table, window, mean, total, phasors)[4] is not None
    assert k.welch_block(x, 0.0, ones, window, mean, total)[4] is None
    with pytest.raises(ValueError):          # x not whole segments
        k.welch_block(x[:1920], 0.0, ones, window, mean, total)
    with pytest.raises(ValueError):          # total of the wrong length
        k.welch_block(x, 0.0, ones, window, mean, total[:-1])
    with pytest.raises(ValueError):          # a first table row that is not ones
        k.welch_block(x, 0.0, table[::-1].copy(), window, mean, total, phasors)
    with pytest.raises(ValueError):          # a 3-row table without the rows' phasors
        k.welch_block(x, 0.0, table, window, mean, total)
    with pytest.raises(ValueError):          # phasors of the wrong length
        k.welch_block(x, 0.0, table, window, mean, total, phasors[:, :-1].copy())
    with pytest.raises(TypeError):           # float64 where float32 is needed
        k.welch_block(x, 0.0, ones, window.astype(np.float64), mean, total)
    with pytest.raises(ValueError):          # no such lane width
        k.welch_block(x, 0.0, ones, window, mean, total, None, 16)
