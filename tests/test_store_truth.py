"""/truth round trip with the simulator's array-valued extras (the indices of its bad hits)."""
import numpy as np

from daq.store import SessionWriter, SignalSpec, open_session


def test_truth_keeps_scalars_and_array_attributes(tmp_path) -> None:
    path = tmp_path / "s.h5"
    writer = SessionWriter.create(path, rig={}, plan={})
    run = writer.begin_run("impact", [SignalSpec("force", "hammer_force", "N", 25600.0)],
                           t_start_s=0.0)
    run.append("force", np.zeros(16, dtype=np.float32))
    run.end(t_end_s=1.0)
    writer.write_truth(run.run_id, {"static_stiffness_N_per_m": 6.67e6,
                                    "double_hits": np.array([1, 4]),
                                    "overrange_hits": np.array([], dtype=int)})
    writer.close()
    with open_session(path) as session:
        truth = session.truth(run.run_id)
    assert truth["static_stiffness_N_per_m"] == 6.67e6
    assert truth["double_hits"] == [1, 4]
    assert truth["overrange_hits"] == []
