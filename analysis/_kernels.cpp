/* The compiled Welch pass of analysis.vibration (optional; numpy does the same without it).
 *
 * The vibration pass visits every sample of a long record once. In numpy each of its steps
 * (deviations from a reference, row sums and the 1x demodulation, sum of squares, minimum and
 * maximum, the Hann window, the transform, the power) is a separate sweep over a 2 MB block,
 * most of them holding the GIL. Here one call does a whole block without the GIL, four Welch
 * segments at a time so that they stay in the core's cache from the row sums to the power:
 *
 *   1. the rows of the four segments: d = x - reference (float32), the row products of d with
 *      the table's columns, sum d^2, minimum and maximum of x, in 4 (SSE) or 8 (AVX2) float32
 *      lanes;
 *   2. the four segments windowed into the four lanes of one array of 4-float vectors, and
 *      transformed together by pocketfft's real FFT (the code behind scipy.fft, vendored in
 *      _vendor/pocketfft), which runs on vectors: one pass of the FFT does all four;
 *   3. each segment's mean removed in the frequency domain, FFT(w (x - m)) = FFT(w x) - m FFT(w),
 *      from the row sums of step 1;
 *   4. the power |X_k|^2 of the segments summed over groups of 8 segments in float32, then in
 *      float64, into the caller's total.
 * Measured on one core of this project's machine, a 2 MB block of 16384-point segments: 2.1 ns
 * per sample against 3.2 for the same steps as separate calls (scipy.fftpack.rfft alone 1.8-2.4:
 * it transforms a whole block and allocates per call).
 *
 * welch_block(x, reference, table, window, mean_packed, total[, row_phasors[, lanes]])
 *     -> (sum_d, sum_d2, minimum, maximum, one_x)
 *   x            float32[n], n whole segments of the window's length N, N a multiple of ROW (128)
 *   reference    the deviations' reference (float32 arithmetic)
 *   table        float32[k * ROW], k = 1 (ones) or 3 (ones, cos, -sin of the 1x within a row):
 *                the row products rows[r, c] = sum_i d[r*ROW+i] table[c, i] (float32, lanes)
 *   window       float32[N]
 *   mean_packed  float64[nb], nb <= N: the window's transform in the half-complex layout
 *                [Re W0, Re W1, Im W1, ...] as far as it is not negligible
 *   total        float64[N / 2 + 1], added to: sum over segments of |FFT(window (x_s - m_s))|^2,
 *                m_s = reference + (sum of the segment's rows[:, 0]) / N
 *   row_phasors  with k = 3: float64[2 * n / ROW], the real then the imaginary parts of the rows'
 *                start phasors p_r
 *   lanes        0 (default): the widest the CPU runs; 4 or 8 to choose (tests run both)
 *   sum_d: the rows[:, 0] added in float64; sum_d2 the rows' float32 sums of d^2 added in
 *   float64; minimum and maximum of x, NaN if x holds one (as numpy's reductions); one_x
 *   (k = 3, else None) the complex sum_r p_r (rows[r, 1] + j rows[r, 2]) in float64. The 4- and
 *   8-lane sums add in different orders, so they differ in float32 rounding, as numpy's own
 *   SIMD sums differ between CPUs.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <cmath>
#include <cstring>
#include <exception>
#include <vector>

#include "pocketfft_hdronly.h"

namespace {

constexpr Py_ssize_t ROW = 128;
constexpr Py_ssize_t POWER_GROUP = 8;   // segments whose squares are summed in float32
constexpr Py_ssize_t FFT_LANES = 4;     // segments transformed together

/* Float32 lanes as one value (GCC/Clang vector extensions). A row's sums run in L lanes, lane l
 * over samples l, l + L, ..., then the lanes are added in order: written out because a compiler
 * does not reorder float sums by itself. L is the width of the CPU's registers, 4 (SSE, any
 * x86-64) or 8 (AVX2, compiled separately and picked at run time): a vector wider than the
 * registers makes GCC keep it in memory (measured 10x slower). */
typedef float lanes4_f __attribute__((vector_size(4 * sizeof(float))));
typedef int lanes4_i __attribute__((vector_size(4 * sizeof(int))));
typedef float lanes8_f __attribute__((vector_size(8 * sizeof(float))));
typedef int lanes8_i __attribute__((vector_size(8 * sizeof(int))));

#define LOAD_LANES(v, p) std::memcpy(&(v), (p), sizeof(v))
/* mask ? a : b, lane by lane (mask lanes all ones or all zeros) */
#define SELECT_LANES(VI, VF, mask, a, b) ((VF)((((VI)(a)) & (mask)) | (((VI)(b)) & ~(mask))))

/* One row of ROW samples at xr with K table columns (K a compile-time constant), in lanes of L
 * floats of types VF, VI. */
#define ROW_SUMS(K, VF, VI, L)                                                                \
    do {                                                                                      \
        VF acc[K], sq = {}, mn, mx, v, t;                                                     \
        VI nan_lanes = {};                                                                    \
        LOAD_LANES(mn, xr);                                                                   \
        mx = mn;                                                                              \
        for (int c = 0; c < K; c++) acc[c] = VF{};                                            \
        for (Py_ssize_t i = 0; i < ROW; i += L) {                                             \
            LOAD_LANES(v, xr + i);                                                            \
            VF d = v - reference;                                                             \
            sq += d * d;                                                                      \
            mn = SELECT_LANES(VI, VF, v < mn, v, mn);                                         \
            mx = SELECT_LANES(VI, VF, v > mx, v, mx);                                         \
            nan_lanes |= v != v;                                                              \
            for (int c = 0; c < K; c++) {                                                     \
                LOAD_LANES(t, table + c * ROW + i);                                           \
                acc[c] += d * t;                                                              \
            }                                                                                 \
        }                                                                                     \
        float row_sq = 0.0f;                                                                  \
        for (int l = 0; l < L; l++) {                                                         \
            row_sq += sq[l];                                                                  \
            m.lo = mn[l] < m.lo ? mn[l] : m.lo;                                               \
            m.hi = mx[l] > m.hi ? mx[l] : m.hi;                                               \
            m.nan_seen |= nan_lanes[l];                                                       \
        }                                                                                     \
        m.sum_d2 += (double)row_sq;                                                           \
        for (int c = 0; c < K; c++) {                                                         \
            float s = 0.0f;                                                                   \
            for (int l = 0; l < L; l++) s += acc[c][l];                                       \
            rows[r * K + c] = s;                                                              \
        }                                                                                     \
    } while (0)

struct Moments {
    double sum_d = 0.0, sum_d2 = 0.0;
    double one_x_re = 0.0, one_x_im = 0.0;
    float lo = INFINITY, hi = -INFINITY;
    int nan_seen = 0;
};

#define ROW_PASS_ARGS                                                                         \
    (const float *x, Py_ssize_t r0, Py_ssize_t r1, float reference, const float *table,      \
     int k, float *rows, Moments &m)

/* Rows r0..r1-1 of x (numpy's minimum/maximum propagate NaN; so does this). A macro, not a
 * template: the AVX2 copy must be compiled under its target attribute, which the code of a
 * template instantiated from it would not get. */
#define ROW_PASS_BODY(VF, VI, L)                                                              \
    {                                                                                         \
        for (Py_ssize_t r = r0; r < r1; r++) {                                                \
            const float *xr = x + r * ROW;                                                    \
            if (k == 1)                                                                       \
                ROW_SUMS(1, VF, VI, L);                                                       \
            else                                                                              \
                ROW_SUMS(3, VF, VI, L);                                                       \
        }                                                                                     \
    }

void row_pass ROW_PASS_ARGS ROW_PASS_BODY(lanes4_f, lanes4_i, 4)

/* The same rows in AVX2 lanes (measured on one core: 0.40 against 0.65 ns per sample). */
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define HAVE_AVX2_PASS 1
__attribute__((target("avx2")))
void row_pass_avx2 ROW_PASS_ARGS ROW_PASS_BODY(lanes8_f, lanes8_i, 8)
#endif

bool cpu_has_avx2()
{
#ifdef HAVE_AVX2_PASS
    return __builtin_cpu_supports("avx2");
#else
    return false;
#endif
}

using RealPlan = pocketfft::detail::pocketfft_r<float>;

/* Segments x[0..m-1] (m <= 4, each N long) windowed into the lanes of work, transformed, their
 * means removed, their squares added to squares[N]. A missing lane repeats segment 0 and is left
 * out of the squares. */
void transform_group(const float *x, Py_ssize_t m, Py_ssize_t N, const float *window,
                     const double *means, const double *mean_packed, Py_ssize_t nb,
                     const RealPlan &plan, lanes4_f *work, float *squares)
{
    const float *seg[FFT_LANES];
    for (Py_ssize_t s = 0; s < FFT_LANES; s++)
        seg[s] = x + (s < m ? s : 0) * N;
    for (Py_ssize_t i = 0; i < N; i++) {
        lanes4_f v = {seg[0][i], seg[1][i], seg[2][i], seg[3][i]};
        work[i] = v * window[i];
    }
    plan.exec(work, 1.0f, true);   // forward, unscaled, half-complex layout: scipy.fftpack.rfft
    for (Py_ssize_t j = 0; j < nb; j++)
        for (Py_ssize_t s = 0; s < m; s++)
            work[j][s] -= (float)(means[s] * mean_packed[j]);
    if (m == FFT_LANES) {
        for (Py_ssize_t i = 0; i < N; i++) {
            lanes4_f p = work[i] * work[i];
            squares[i] += ((p[0] + p[1]) + p[2]) + p[3];
        }
    } else {
        for (Py_ssize_t i = 0; i < N; i++) {
            lanes4_f p = work[i] * work[i];
            float s_i = 0.0f;
            for (Py_ssize_t s = 0; s < m; s++)
                s_i += p[s];
            squares[i] += s_i;
        }
    }
}

/* squares (half-complex, N numbers) into total (N/2 + 1 bins) in float64, then cleared */
void flush_power(float *squares, Py_ssize_t N, double *total)
{
    total[0] += squares[0];
    for (Py_ssize_t bin = 1; bin < N / 2; bin++)
        total[bin] += (double)squares[2 * bin - 1] + (double)squares[2 * bin];
    total[N / 2] += squares[N - 1];
    std::memset(squares, 0, (size_t)N * sizeof(float));
}

struct Block {
    const float *x;
    Py_ssize_t n, N;
    float reference;
    const float *table;
    int k;
    const float *window;
    const double *mean_packed;
    Py_ssize_t nb;
    double *total;
    const double *row_phasors;   // k = 3: [Re p_0.., Im p_0..]
    bool avx2;
};

/* sum_r p_r (c_r + j s_r) over rows r0..r1-1, as the real 2 x 2 product [Re p, Im p]^T [c, s] */
void add_one_x(const Block &b, const float *rows, Py_ssize_t r0, Py_ssize_t r1, Moments &m)
{
    const Py_ssize_t n_rows = b.n / ROW;
    const double *re = b.row_phasors, *im = b.row_phasors + n_rows;
    double m00 = 0.0, m01 = 0.0, m10 = 0.0, m11 = 0.0;
    for (Py_ssize_t r = r0; r < r1; r++) {
        double c = rows[r * 3 + 1], s = rows[r * 3 + 2];
        m00 += re[r] * c;
        m01 += re[r] * s;
        m10 += im[r] * c;
        m11 += im[r] * s;
    }
    m.one_x_re += m00 - m11;
    m.one_x_im += m01 + m10;
}

/* The whole block, four segments at a time (see the head of this file). Runs without the GIL;
 * throws std::bad_alloc. */
Moments welch_block_pass(const Block &b)
{
    thread_local std::vector<lanes4_f> work;
    thread_local std::vector<float> squares, rows;
    work.resize((size_t)b.N);
    squares.assign((size_t)b.N, 0.0f);
    rows.resize((size_t)(b.n / ROW * b.k));
    auto plan = pocketfft::detail::get_plan<RealPlan>((size_t)b.N);
    const Py_ssize_t rows_per_segment = b.N / ROW, n_seg = b.n / b.N;
    Moments m;
    Py_ssize_t in_group = 0;   // segments in squares since the last flush
    for (Py_ssize_t s0 = 0; s0 < n_seg; s0 += FFT_LANES) {
        Py_ssize_t count = n_seg - s0 < FFT_LANES ? n_seg - s0 : FFT_LANES;
        Py_ssize_t r0 = s0 * rows_per_segment, r1 = (s0 + count) * rows_per_segment;
#ifdef HAVE_AVX2_PASS
        if (b.avx2)
            row_pass_avx2(b.x, r0, r1, b.reference, b.table, b.k, rows.data(), m);
        else
#endif
            row_pass(b.x, r0, r1, b.reference, b.table, b.k, rows.data(), m);
        if (b.k == 3)
            add_one_x(b, rows.data(), r0, r1, m);
        double means[FFT_LANES];
        for (Py_ssize_t s = 0; s < count; s++) {
            double sum = 0.0;
            for (Py_ssize_t r = r0 + s * rows_per_segment; r < r0 + (s + 1) * rows_per_segment; r++)
                sum += rows[r * b.k];
            m.sum_d += sum;
            means[s] = b.reference + sum / (double)b.N;
        }
        transform_group(b.x + s0 * b.N, count, b.N, b.window, means, b.mean_packed, b.nb, *plan,
                        work.data(), squares.data());
        in_group += count;
        if (in_group >= POWER_GROUP) {
            flush_power(squares.data(), b.N, b.total);
            in_group = 0;
        }
    }
    if (in_group)
        flush_power(squares.data(), b.N, b.total);
    return m;
}

int get_buffer(PyObject *obj, Py_buffer *view, bool writable, const char *name,
               const char *format, Py_ssize_t itemsize)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    if (view->itemsize != itemsize || view->format == NULL
        || std::strcmp(view->format + (view->format[0] == '<' || view->format[0] == '='),
                       format) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous array of '%s', got '%s'",
                     name, format, view->format ? view->format : "?");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* The buffers of one call, released together whatever happens. */
struct Buffers {
    Py_buffer views[6];
    int held = 0;
    ~Buffers()
    {
        for (int i = 0; i < held; i++)
            PyBuffer_Release(&views[i]);
    }
    Py_buffer *get(PyObject *obj, bool writable, const char *name, const char *format,
                   Py_ssize_t itemsize)
    {
        if (get_buffer(obj, &views[held], writable, name, format, itemsize) < 0)
            return nullptr;
        return &views[held++];
    }
};

const char *check_sizes(const Block &b, Py_ssize_t table_len, Py_ssize_t total_len,
                        Py_ssize_t phasors_len)
{
    if (b.N == 0 || b.N % ROW || b.n == 0 || b.n % b.N)
        return "welch_block: x must be whole segments of the window's length, a multiple of 128";
    if (table_len != ROW * b.k || (b.k != 1 && b.k != 3))
        return "welch_block: table must be 1 x 128 or 3 x 128";
    for (Py_ssize_t i = 0; i < ROW; i++)
        if (b.table[i] != 1.0f)
            return "welch_block: the table's first row must be ones (the row sums)";
    if (b.nb < 1 || b.nb > b.N)
        return "welch_block: mean_packed must hold 1..N numbers";
    if (total_len != b.N / 2 + 1)
        return "welch_block: total must hold N/2 + 1 numbers";
    if ((b.k == 3) != (phasors_len >= 0) || (b.k == 3 && phasors_len != 2 * (b.n / ROW)))
        return "welch_block: row_phasors (2 x n/128) go with a 3-row table, and only with it";
    return nullptr;
}

PyObject *welch_block(PyObject *, PyObject *args)
{
    PyObject *x_obj, *table_obj, *window_obj, *mean_obj, *total_obj, *phasors_obj = Py_None;
    double reference;
    int lanes = 0;
    if (!PyArg_ParseTuple(args, "OdOOOO|Oi", &x_obj, &reference, &table_obj, &window_obj,
                          &mean_obj, &total_obj, &phasors_obj, &lanes))
        return NULL;
    if (lanes != 0 && lanes != 4 && lanes != 8) {
        PyErr_SetString(PyExc_ValueError, "welch_block: lanes must be 0 (the widest the CPU "
                        "has), 4 or 8");
        return NULL;
    }
    if (lanes == 8 && !cpu_has_avx2()) {
        PyErr_SetString(PyExc_ValueError, "welch_block: 8 lanes need AVX2, which this CPU or "
                        "build has not");
        return NULL;
    }
    Buffers held;
    Py_buffer *x = held.get(x_obj, false, "x", "f", 4);
    Py_buffer *table = x ? held.get(table_obj, false, "table", "f", 4) : nullptr;
    Py_buffer *window = table ? held.get(window_obj, false, "window", "f", 4) : nullptr;
    Py_buffer *mean = window ? held.get(mean_obj, false, "mean_packed", "d", 8) : nullptr;
    Py_buffer *total = mean ? held.get(total_obj, true, "total", "d", 8) : nullptr;
    if (total == nullptr)
        return NULL;
    Py_buffer *phasors = nullptr;
    if (phasors_obj != Py_None
        && (phasors = held.get(phasors_obj, false, "row_phasors", "d", 8)) == nullptr)
        return NULL;
    Block b{(const float *)x->buf, x->len / 4, window->len / 4, (float)reference,
            (const float *)table->buf, (int)(table->len / 4 / ROW), (const float *)window->buf,
            (const double *)mean->buf, mean->len / 8, (double *)total->buf,
            phasors ? (const double *)phasors->buf : nullptr, lanes != 4 && cpu_has_avx2()};
    if (const char *why = check_sizes(b, table->len / 4, total->len / 8,
                                      phasors ? phasors->len / 8 : -1)) {
        PyErr_SetString(PyExc_ValueError, why);
        return NULL;
    }
    Moments m;
    bool out_of_memory = false;
    Py_BEGIN_ALLOW_THREADS
    try {
        m = welch_block_pass(b);
    } catch (const std::exception &) {   // std::bad_alloc from the work arrays or the plan
        out_of_memory = true;
    }
    Py_END_ALLOW_THREADS
    if (out_of_memory)
        return PyErr_NoMemory();
    PyObject *one_x = b.k == 3 ? PyComplex_FromDoubles(m.one_x_re, m.one_x_im) : Py_NewRef(Py_None);
    if (one_x == NULL)
        return NULL;
    return Py_BuildValue("ddddN", m.sum_d, m.sum_d2, (double)(m.nan_seen ? NAN : m.lo),
                         (double)(m.nan_seen ? NAN : m.hi), one_x);
}

PyMethodDef methods[] = {
    {"welch_block", welch_block, METH_VARARGS,
     "welch_block(x, reference, table, window, mean_packed, total[, row_phasors[, lanes]]) -> "
     "(sum_d, sum_d2, minimum, maximum, one_x)"},
    {NULL, NULL, 0, NULL},
};

PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "analysis._kernels",
    "The compiled Welch pass of analysis.vibration (see the C++ source's head).", -1, methods,
    NULL, NULL, NULL, NULL,
};

}  // namespace

PyMODINIT_FUNC PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
