/* Fused single-precision passes of analysis.vibration (optional; numpy does the same without it).
 *
 * The vibration pass visits every sample of a long record once. In numpy each of its small steps
 * (deviations from a reference, row sums and the 1x demodulation, sum of squares, minimum and
 * maximum, the Hann window) is a separate sweep over a 2 MB block; here they are one loop, and
 * the power of the transformed segments a second one. Both release the GIL, so that two signals
 * analysed in two threads run at once.
 *
 * block_pass(x, reference, table, window, windowed, rows) -> (sum_d2, minimum, maximum)
 *   x         float32[n], n whole segments of the window's length N, N a multiple of ROW (128)
 *   table     float32[k * ROW] (k x ROW, k <= 4): rows[r, c] = sum_i d[r*ROW+i] table[c, i]
 *   window    float32[N]; windowed (float32[n], written; may be x itself) = x * window, segment
 *             by segment
 *   rows      float32[n / ROW * k], written
 *   d = x - reference in float32 (as numpy's float32 subtract), sums over a row in float32 in
 *   16 lanes, sum_d2 the rows' float32 sums of d^2 added in float64; minimum and maximum of x
 *   (NaN if x holds one, as numpy's reductions).
 *
 * add_power(spectra, nperseg, total)
 *   spectra   float32[m * N]: m half-complex rows of N = nperseg (even) numbers,
 *             [Re X0, Re X1, Im X1, ..., Re X(N/2)]
 *   total     float64[N / 2 + 1], total[k] += sum over rows of |X_k|^2, the squares summed over
 *             groups of 8 rows in float32, then in float64 (as analysis.vibration._add_power).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define ROW 128
#define LANES 16
#define MAX_COLUMNS 4
#define GROUP 8

static int get_buffer(PyObject *obj, Py_buffer *view, int writable, const char *name,
                      const char *format, Py_ssize_t itemsize)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    if (view->itemsize != itemsize || view->format == NULL
        || strcmp(view->format + (view->format[0] == '<' || view->format[0] == '='), format) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous array of '%s', got '%s'",
                     name, format, view->format ? view->format : "?");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* One row of ROW samples with K table columns (K a compile-time constant: the lane loops vectorise). */
#define FUSED_ROW(K)                                                                          \
    do {                                                                                      \
        float acc[K][LANES], sq[LANES], mn[LANES], mx[LANES];                                 \
        int nan_lane[LANES];                                                                  \
        for (int l = 0; l < LANES; l++) {                                                     \
            sq[l] = 0.0f; mn[l] = xr[l]; mx[l] = xr[l]; nan_lane[l] = 0;                      \
            for (int c = 0; c < K; c++) acc[c][l] = 0.0f;                                     \
        }                                                                                     \
        for (int i = 0; i < ROW; i += LANES) {                                                \
            for (int l = 0; l < LANES; l++) {                                                 \
                float v = xr[i + l];                                                          \
                float d = v - reference;                                                      \
                sq[l] += d * d;                                                               \
                mn[l] = v < mn[l] ? v : mn[l];                                                \
                mx[l] = v > mx[l] ? v : mx[l];                                                \
                nan_lane[l] |= v != v;                                                        \
                yr[i + l] = v * wr[i + l];                                                    \
                for (int c = 0; c < K; c++) acc[c][l] += d * table[c * ROW + i + l];          \
            }                                                                                 \
        }                                                                                     \
        float row_sq = 0.0f;                                                                  \
        for (int l = 0; l < LANES; l++) {                                                     \
            row_sq += sq[l];                                                                  \
            lo = mn[l] < lo ? mn[l] : lo;                                                     \
            hi = mx[l] > hi ? mx[l] : hi;                                                     \
            nan_seen |= nan_lane[l];                                                          \
        }                                                                                     \
        total_d2 += (double)row_sq;                                                           \
        for (int c = 0; c < K; c++) {                                                         \
            float s = 0.0f;                                                                   \
            for (int l = 0; l < LANES; l++) s += acc[c][l];                                   \
            rows[r * K + c] = s;                                                              \
        }                                                                                     \
    } while (0)

static void fused_rows(const float *x, Py_ssize_t n, float reference, const float *table, int k,
                       const float *window, Py_ssize_t nperseg, float *windowed, float *rows,
                       double *sum_d2, float *minimum, float *maximum)
{
    double total_d2 = 0.0;
    float lo = INFINITY, hi = -INFINITY;
    int nan_seen = 0;
    float xr[ROW];   /* the row, copied first: windowed may be x itself (written in place) */
    for (Py_ssize_t r = 0; r < n / ROW; r++) {
        memcpy(xr, x + r * ROW, sizeof xr);
        const float *wr = window + (r * ROW) % nperseg;
        float *yr = windowed + r * ROW;
        switch (k) {   /* numpy's minimum/maximum propagate NaN; so does this */
        case 1: FUSED_ROW(1); break;
        case 2: FUSED_ROW(2); break;
        case 3: FUSED_ROW(3); break;
        default: FUSED_ROW(4); break;
        }
    }
    *sum_d2 = total_d2;
    *minimum = nan_seen ? NAN : lo;
    *maximum = nan_seen ? NAN : hi;
}

static PyObject *block_pass(PyObject *self, PyObject *args)
{
    PyObject *x_obj, *table_obj, *window_obj, *windowed_obj, *rows_obj;
    double reference;
    Py_buffer x, table, window, windowed, rows;
    if (!PyArg_ParseTuple(args, "OdOOOO", &x_obj, &reference, &table_obj, &window_obj,
                          &windowed_obj, &rows_obj))
        return NULL;
    if (get_buffer(x_obj, &x, 0, "x", "f", 4) < 0)
        return NULL;
    if (get_buffer(table_obj, &table, 0, "table", "f", 4) < 0)
        goto fail_x;
    if (get_buffer(window_obj, &window, 0, "window", "f", 4) < 0)
        goto fail_table;
    if (get_buffer(windowed_obj, &windowed, 1, "windowed", "f", 4) < 0)
        goto fail_window;
    if (get_buffer(rows_obj, &rows, 1, "rows", "f", 4) < 0)
        goto fail_windowed;

    Py_ssize_t n = x.len / 4, nperseg = window.len / 4, tab = table.len / 4;
    int k = (int)(tab / ROW);
    if (n == 0 || windowed.len != x.len || nperseg == 0 || nperseg % ROW || n % nperseg
        || tab % ROW || k < 1 || k > MAX_COLUMNS || rows.len / 4 != (n / ROW) * k) {
        PyErr_SetString(PyExc_ValueError, "block_pass: inconsistent sizes (x whole segments of "
                        "the window's length, a multiple of 128; windowed as long as x; table "
                        "k x 128 with k <= 4; rows n/128 x k)");
        goto fail_rows;
    }
    double sum_d2;
    float minimum, maximum;
    Py_BEGIN_ALLOW_THREADS
    fused_rows((const float *)x.buf, n, (float)reference, (const float *)table.buf, k,
               (const float *)window.buf, nperseg, (float *)windowed.buf, (float *)rows.buf,
               &sum_d2, &minimum, &maximum);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&rows);
    PyBuffer_Release(&windowed);
    PyBuffer_Release(&window);
    PyBuffer_Release(&table);
    PyBuffer_Release(&x);
    return Py_BuildValue("ddd", sum_d2, (double)minimum, (double)maximum);

fail_rows:
    PyBuffer_Release(&rows);
fail_windowed:
    PyBuffer_Release(&windowed);
fail_window:
    PyBuffer_Release(&window);
fail_table:
    PyBuffer_Release(&table);
fail_x:
    PyBuffer_Release(&x);
    return NULL;
}

static void power_rows(const float *spectra, Py_ssize_t m, Py_ssize_t n, double *total,
                       float *squares)
{
    for (Py_ssize_t a = 0; a < m; a += GROUP) {
        Py_ssize_t b = a + GROUP < m ? a + GROUP : m;
        memset(squares, 0, (size_t)n * sizeof(float));
        for (Py_ssize_t r = a; r < b; r++) {
            const float *y = spectra + r * n;
            for (Py_ssize_t j = 0; j < n; j++)
                squares[j] += y[j] * y[j];
        }
        total[0] += squares[0];
        for (Py_ssize_t bin = 1; bin < n / 2; bin++)
            total[bin] += (double)squares[2 * bin - 1] + (double)squares[2 * bin];
        total[n / 2] += squares[n - 1];
    }
}

static PyObject *add_power(PyObject *self, PyObject *args)
{
    PyObject *spectra_obj, *total_obj;
    Py_ssize_t nperseg;
    Py_buffer spectra, total;
    if (!PyArg_ParseTuple(args, "OnO", &spectra_obj, &nperseg, &total_obj))
        return NULL;
    if (get_buffer(spectra_obj, &spectra, 0, "spectra", "f", 4) < 0)
        return NULL;
    if (get_buffer(total_obj, &total, 1, "total", "d", 8) < 0) {
        PyBuffer_Release(&spectra);
        return NULL;
    }
    PyObject *result = NULL;
    if (nperseg < 2 || nperseg % 2 || (spectra.len / 4) % nperseg
        || total.len / 8 != nperseg / 2 + 1) {
        PyErr_SetString(PyExc_ValueError, "add_power: spectra must be rows of an even length N "
                        "and total N/2 + 1 numbers");
        goto done;
    }
    float *squares = PyMem_RawMalloc((size_t)nperseg * sizeof(float));
    if (squares == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    power_rows((const float *)spectra.buf, (spectra.len / 4) / nperseg, nperseg,
               (double *)total.buf, squares);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(squares);
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&total);
    PyBuffer_Release(&spectra);
    return result;
}

static PyMethodDef methods[] = {
    {"block_pass", block_pass, METH_VARARGS,
     "block_pass(x, reference, table, window, windowed, rows) -> (sum_d2, minimum, maximum)"},
    {"add_power", add_power, METH_VARARGS, "add_power(spectra, nperseg, total)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "analysis._kernels",
    "Fused single-precision passes of analysis.vibration (see the C source's head).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
