/* citysim-twin native accelerator: parse numeric CSV columns, gather rows, per-run medians.
 *
 * Plain C (no Python headers), loaded through ctypes by citysim_twin.io.fastcsv, which compiles
 * it on first use with the system C compiler and falls back to polars when none is available.
 * ctypes releases the GIL around each call; the work is split over `nthreads` POSIX threads.
 *
 * Numbers: [+-]digits[.digits][(e|E)[+-]digits]. With at most 15 significant digits and a
 * decimal exponent within +-22 the value is one correctly rounded IEEE operation on exact
 * operands (the same double as strtod); anything longer goes through strtod. Any other cell
 * (empty, "nan", text, quotes) is an error: the caller then falls back to a reader that reports
 * every problem with its row and column. This parser never guesses; every value it returns is
 * finite, and integer columns (as asked) hold integers within their range.
 */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#define MAX_THREADS 64

static const double POW10[23] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,
                                 1e8,  1e9,  1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
                                 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

enum { OK = 0, BAD_NUMBER = 1, TOO_FEW = 2, TOO_MANY = 3, BAD_INTEGER = 4 };

/* One number starting at p; returns the end pointer (at ',', '\r', '\n' or end), NULL if bad. */
static const char *parse_number(const char *p, const char *end, double *value) {
    const char *s = p;
    int neg = 0;
    if (p < end && (*p == '-' || *p == '+')) {
        neg = *p == '-';
        p++;
    }
    uint64_t mant = 0;
    int digits = 0, exp10 = 0, any = 0;
    while (p < end && (unsigned)(*p - '0') < 10) {
        if (digits < 19) {
            mant = mant * 10 + (uint64_t)(*p - '0');
            if (mant) digits++;
        } else {
            exp10++;
            digits++;
        }
        any = 1;
        p++;
    }
    if (p < end && *p == '.') {
        p++;
        while (p < end && (unsigned)(*p - '0') < 10) {
            if (digits < 19) {
                mant = mant * 10 + (uint64_t)(*p - '0');
                if (mant) digits++;
                exp10--;
            } else {
                digits++;
            }
            any = 1;
            p++;
        }
    }
    if (!any) return NULL;
    if (p < end && (*p == 'e' || *p == 'E')) {
        p++;
        int eneg = 0, e = 0, edig = 0;
        if (p < end && (*p == '-' || *p == '+')) {
            eneg = *p == '-';
            p++;
        }
        while (p < end && (unsigned)(*p - '0') < 10) {
            if (e < 100000) e = e * 10 + (*p - '0');
            edig = 1;
            p++;
        }
        if (!edig) return NULL;
        exp10 += eneg ? -e : e;
    }
    if (p < end && *p != ',' && *p != '\n' && *p != '\r') return NULL;
    double v;
    if (digits <= 15 && exp10 >= -22 && exp10 <= 22) {
        v = (double)mant; /* exact: mant < 10^15 < 2^53 */
        v = exp10 < 0 ? v / POW10[-exp10] : v * POW10[exp10];
        *value = neg ? -v : v;
    } else {
        char buf[128];
        size_t n = (size_t)(p - s);
        if (n >= sizeof buf) return NULL;
        memcpy(buf, s, n);
        buf[n] = 0;
        char *stop;
        v = strtod(buf, &stop);
        if (stop != buf + n || v - v != 0.0) return NULL; /* also refuses inf and nan */
        *value = v;
    }
    return p;
}

/* parse_number for a whole cell [s, e): the common short plain decimal ("-123.456") without
 * per-digit bookkeeping; everything else goes to parse_number. Returns 1 when valid. */
static inline int parse_cell(const char *s, const char *e, double *value) {
    const char *p = s;
    int neg = 0;
    if (p < e && *p == '-') {
        neg = 1;
        p++;
    }
    const int n = (int)(e - p);
    if (n == 0 || n > 16) goto general;
    uint64_t mant = 0;
    int dot = -1;
    for (int i = 0; i < n; i++) {
        unsigned d = (unsigned)(p[i] - '0');
        if (d < 10)
            mant = mant * 10 + d;
        else if (p[i] == '.' && dot < 0)
            dot = i;
        else
            goto general;
    }
    const int ndigits = n - (dot >= 0);
    if (ndigits == 0 || ndigits > 15) goto general;
    const int frac = dot >= 0 ? n - dot - 1 : 0;
    double v = (double)mant; /* at most 15 digits: exact, and so is 10^frac */
    if (frac) v /= POW10[frac];
    *value = neg ? -v : v;
    return 1;
general:
    return parse_number(s, e, value) == e;
}

/* ---- threads --------------------------------------------------------------------------- */
typedef void *(*worker_fn)(void *);

static void run_threads(worker_fn fn, void *items, size_t item_size, int n) {
    pthread_t tid[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    for (int t = 1; t < n; t++)
        started[t] = pthread_create(&tid[t], NULL, fn, (char *)items + item_size * t) == 0;
    if (n > 0) fn(items);
    for (int t = 1; t < n; t++) {
        if (started[t])
            pthread_join(tid[t], NULL);
        else
            fn((char *)items + item_size * t); /* could not start a thread: do it here */
    }
}

static int clamp_threads(int n) { return n < 1 ? 1 : (n > MAX_THREADS ? MAX_THREADS : n); }

/* ---- counting rows ---------------------------------------------------------------------- */
typedef struct {
    const char *begin, *end;
    int64_t rows;
} CountJob;

static void *count_worker(void *arg) {
    CountJob *j = (CountJob *)arg;
    const char *p = j->begin;
    int64_t n = 0;
    while (p < j->end) {
        const char *nl = memchr(p, '\n', (size_t)(j->end - p));
        n++;
        if (nl == NULL) break;
        p = nl + 1;
    }
    j->rows = n;
    return NULL;
}

/* Split data[0:len) (the rows after the header; a final line end is ignored) into at most
 * nthreads chunks of whole lines. Writes nchunks+1 byte offsets to bounds and the row count of
 * each chunk to rows; returns the number of chunks. */
int64_t fcsv_split(const char *data, int64_t len, int nthreads, int64_t *bounds, int64_t *rows) {
    nthreads = clamp_threads(nthreads);
    if (len > 0 && data[len - 1] == '\n') len--;
    if (len > 0 && data[len - 1] == '\r') len--;
    if (len < (1 << 20)) nthreads = 1;
    CountJob jobs[MAX_THREADS];
    int n = 0;
    int64_t pos = 0;
    for (int t = 0; t < nthreads && pos < len; t++) {
        int64_t cut = t == nthreads - 1 ? len : len * (t + 1) / nthreads;
        if (cut < pos) cut = pos;
        if (cut < len) {
            const char *nl = memchr(data + cut, '\n', (size_t)(len - cut));
            cut = nl ? (int64_t)(nl - data) + 1 : len;
        }
        jobs[n].begin = data + pos;
        jobs[n].end = data + cut;
        bounds[n] = pos;
        n++;
        pos = cut;
    }
    bounds[n] = pos;
    run_threads(count_worker, jobs, sizeof(CountJob), n);
    for (int t = 0; t < n; t++) rows[t] = jobs[t].rows;
    return n;
}

/* ---- parsing --------------------------------------------------------------------------- */
typedef struct {
    const char *begin, *end;
    int64_t first_row;
    int ncols;
    const int32_t *slot;
    double *const *out;
    const uint8_t *integral; /* per output column: values must be integers in [lo, hi] */
    const double *lo, *hi;
    const int64_t *stride; /* per output column: keep rows 0, s, 2s, ... (every cell is checked) */
    int64_t err_row;
    int32_t err_field, err_code;
} ParseJob;

/* Parse cell [s, e) into output column k at row; checks integer columns. Returns 0 or an error. */
static inline int store(ParseJob *j, int k, const char *s, const char *e, int64_t row) {
    double v;
    if (!parse_cell(s, e, &v)) return BAD_NUMBER;
    if (j->integral[k] && (v != floor(v) || v < j->lo[k] || v > j->hi[k])) return BAD_INTEGER;
    const int64_t every = j->stride[k];
    if (every == 1)
        j->out[k][row] = v;
    else if (row % every == 0)
        j->out[k][row / every] = v;
    return OK;
}

/* Bit g of the result is set when block[g] is ',' or '\n' (64 bytes from b; b+64 <= limit). */
static inline uint64_t delimiter_mask(const char *b) {
#if defined(__SSE2__)
    const __m128i comma = _mm_set1_epi8(','), nl = _mm_set1_epi8('\n');
    uint64_t m = 0;
    for (int k = 0; k < 4; k++) {
        __m128i x = _mm_loadu_si128((const __m128i *)(b + 16 * k));
        __m128i hit = _mm_or_si128(_mm_cmpeq_epi8(x, comma), _mm_cmpeq_epi8(x, nl));
        m |= (uint64_t)(uint32_t)_mm_movemask_epi8(hit) << (16 * k);
    }
    return m;
#else
    uint64_t m = 0;
    for (int g = 0; g < 64; g++) m |= (uint64_t)(b[g] == ',' || b[g] == '\n') << g;
    return m;
#endif
}

/* One field [s, d) ending at delimiter d; the next field starts at d + 1. Returns 0 or an error. */
static inline int take_field(ParseJob *j, const char *s, const char *d, int *f, int64_t *row) {
    const int ncols = j->ncols;
    const int k = j->slot[*f];
    if (*d == '\n') {
        const char *stop = (d > s && d[-1] == '\r') ? d - 1 : d;
        if (*f != ncols - 1) return TOO_FEW;
        if (k >= 0) {
            const int code = store(j, k, s, stop, *row);
            if (code != OK) return code;
        }
        *f = 0;
        (*row)++;
        return OK;
    }
    if (*f == ncols - 1) return TOO_MANY;
    if (k >= 0) {
        const int code = store(j, k, s, d, *row);
        if (code != OK) return code;
    }
    (*f)++;
    return OK;
}

static void *parse_worker(void *arg) {
    ParseJob *j = (ParseJob *)arg;
    const char *p = j->begin, *end = j->end, *field = j->begin;
    int f = 0, code = OK;
    int64_t row = j->first_row;
    /* whole 64-byte blocks: delimiters from bit masks */
    while (p + 64 <= end) {
        uint64_t m = delimiter_mask(p);
        while (m) {
            const char *d = p + __builtin_ctzll(m);
            m &= m - 1;
            if ((code = take_field(j, field, d, &f, &row)) != OK) goto fail;
            field = d + 1;
        }
        p += 64;
    }
    for (; p < end; p++) { /* the tail, byte by byte */
        if (*p == ',' || *p == '\n') {
            if ((code = take_field(j, field, p, &f, &row)) != OK) goto fail;
            field = p + 1;
        }
    }
    if (field < end || f != 0) { /* last row without a line end */
        const char *stop = (end > field && end[-1] == '\r') ? end - 1 : end;
        int k = j->slot[f];
        if (f != j->ncols - 1) {
            code = TOO_FEW;
            goto fail;
        }
        if (k >= 0 && (code = store(j, k, field, stop, row)) != OK) goto fail;
        row++;
    }
    return NULL;
fail:
    j->err_row = row, j->err_field = f, j->err_code = code;
    return NULL;
}

/* Parse the chunks found by fcsv_split. slot[f] is the output column of field f (-1: skip);
 * out[k] has room for every stride[k]-th row; where integral[k], values must be integers in
 * [lo[k], hi[k]].
 * Returns 0, or an error code with err[0] = 0-based row and err[1] = 0-based field of the
 * first problem found. */
int32_t fcsv_parse(const char *data, const int64_t *bounds, const int64_t *rows, int64_t nchunks,
                   int32_t ncols, const int32_t *slot, double *const *out,
                   const uint8_t *integral, const double *lo, const double *hi,
                   const int64_t *stride, int64_t *err) {
    ParseJob jobs[MAX_THREADS];
    int64_t first = 0;
    if (nchunks > MAX_THREADS) return -1;
    for (int t = 0; t < nchunks; t++) {
        jobs[t].begin = data + bounds[t];
        jobs[t].end = data + bounds[t + 1];
        jobs[t].first_row = first;
        jobs[t].ncols = ncols;
        jobs[t].slot = slot;
        jobs[t].out = out;
        jobs[t].integral = integral;
        jobs[t].lo = lo;
        jobs[t].hi = hi;
        jobs[t].stride = stride;
        jobs[t].err_row = -1;
        jobs[t].err_field = 0;
        jobs[t].err_code = OK;
        first += rows[t];
    }
    run_threads(parse_worker, jobs, sizeof(ParseJob), (int)nchunks);
    for (int t = 0; t < nchunks; t++) {
        if (jobs[t].err_code != OK) {
            err[0] = jobs[t].err_row;
            err[1] = jobs[t].err_field;
            return jobs[t].err_code;
        }
    }
    return OK;
}

/* ---- gathering rows ---------------------------------------------------------------------- */
typedef struct {
    const double *const *src;
    double *const *dst;
    const double *scale;
    int ncols;
    const int64_t *idx;
    int64_t lo, hi;
} GatherJob;

static void *gather_worker(void *arg) {
    GatherJob *j = (GatherJob *)arg;
    for (int c = 0; c < j->ncols; c++) {
        const double *s = j->src[c];
        double *d = j->dst[c];
        const double k = j->scale[c];
        if (k == 1.0)
            for (int64_t i = j->lo; i < j->hi; i++) d[i] = s[j->idx[i]];
        else
            for (int64_t i = j->lo; i < j->hi; i++) d[i] = s[j->idx[i]] * k;
    }
    return NULL;
}

/* dst[c][i] = src[c][idx[i]] * scale[c] for every column c and i < n (idx must be in range). */
void fcsv_gather(const double *const *src, double *const *dst, int32_t ncols, const int64_t *idx,
                 int64_t n, int32_t nthreads, const double *scale) {
    nthreads = clamp_threads(nthreads);
    if (n < 100000) nthreads = 1;
    GatherJob jobs[MAX_THREADS];
    for (int t = 0; t < nthreads; t++) {
        jobs[t].src = src, jobs[t].dst = dst, jobs[t].ncols = ncols, jobs[t].idx = idx;
        jobs[t].scale = scale;
        jobs[t].lo = n * t / nthreads, jobs[t].hi = n * (t + 1) / nthreads;
    }
    run_threads(gather_worker, jobs, sizeof(GatherJob), nthreads);
}

/* ---- per-run medians --------------------------------------------------------------------- */
static void swap(double *a, double *b) {
    double t = *a;
    *a = *b;
    *b = t;
}

/* k-th smallest of a[0:n) (quickselect, median-of-three pivot); a is reordered. */
static double select_kth(double *a, int64_t n, int64_t k) {
    int64_t lo = 0, hi = n - 1;
    while (hi > lo) {
        int64_t mid = lo + (hi - lo) / 2;
        if (a[mid] < a[lo]) swap(&a[mid], &a[lo]);
        if (a[hi] < a[lo]) swap(&a[hi], &a[lo]);
        if (a[hi] < a[mid]) swap(&a[hi], &a[mid]);
        double pivot = a[mid];
        int64_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) i++;
            while (a[j] > pivot) j--;
            if (i <= j) {
                swap(&a[i], &a[j]);
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return a[k];
    }
    return a[k];
}

/* For runs [starts[g], starts[g+1]) of values (starts[ngroups] = n), out[row] = the run's
 * median (mean of the two middle values for an even count; NaN-free input). scratch: n doubles.
 * out and scratch may both be `values` itself (in place: the values are consumed). */
void fcsv_run_median(const double *values, const int64_t *starts, int64_t ngroups, double *out,
                     double *scratch) {
    for (int64_t g = 0; g < ngroups; g++) {
        int64_t a = starts[g], b = starts[g + 1], m = b - a;
        if (m <= 0) continue;
        double *s = scratch + a;
        if (s != values + a) memcpy(s, values + a, sizeof(double) * (size_t)m);
        double med = select_kth(s, m, m / 2);
        if (m % 2 == 0) {
            double lower = s[0]; /* after selection, s[0:m/2) <= med: take their maximum */
            for (int64_t i = 1; i < m / 2; i++)
                if (s[i] > lower) lower = s[i];
            med = 0.5 * (lower + med);
        }
        for (int64_t i = a; i < b; i++) out[i] = med;
    }
}

/* ---- ordering by vehicle ------------------------------------------------------------------ */
/* Stable order of integer-valued keys in [lo, hi] (counting sort): order[k] is the index of the
 * k-th row by key, rows with equal keys in their original order. count: hi - lo + 2 int64s. */
void fcsv_stable_order(const double *keys, int64_t n, int64_t lo, int64_t hi, int64_t *order,
                       int64_t *count) {
    const int64_t m = hi - lo + 1;
    memset(count, 0, sizeof(int64_t) * (size_t)(m + 1));
    for (int64_t i = 0; i < n; i++) count[(int64_t)keys[i] - lo + 1]++;
    for (int64_t k = 0; k < m; k++) count[k + 1] += count[k];
    for (int64_t i = 0; i < n; i++) order[count[(int64_t)keys[i] - lo]++] = i;
}

/* ---- lane raster lookup ------------------------------------------------------------------- */
/* out[i] = labels[trunc(Y[i]) - y0][trunc(X[i]) - x0] (row-major h x w int16), or -1 when the
 * pixel is outside the raster or the position is not finite (the official laneId rule). */
void fcsv_raster_lookup(const double *X, const double *Y, int64_t n, const int16_t *labels,
                        int64_t h, int64_t w, int64_t x0, int64_t y0, int32_t *out) {
    for (int64_t i = 0; i < n; i++) {
        const double x = X[i], y = Y[i];
        int32_t v = -1;
        if (x - x != 0.0 || y - y != 0.0 || x >= 2147483648.0 || x <= -2147483648.0 ||
            y >= 2147483648.0 || y <= -2147483648.0) {
            out[i] = v;
            continue;
        }
        const int64_t c = (int64_t)x - x0, r = (int64_t)y - y0; /* casts truncate toward 0 */
        if (c >= 0 && c < w && r >= 0 && r < h) v = labels[r * w + c];
        out[i] = v;
    }
}

/* ---- box dimensions ------------------------------------------------------------------------ */
/* out[i] = distance between corners (ax, ay) and (bx, by) [same unit]: sqrt(dx² + dy²), the
 * same operations in the same order as the numpy fallback (no overflow at vehicle sizes). */
void fcsv_distance(const double *ax, const double *ay, const double *bx, const double *by,
                   int64_t n, double *out) {
    for (int64_t i = 0; i < n; i++) {
        const double dx = ax[i] - bx[i], dy = ay[i] - by[i];
        out[i] = sqrt(dx * dx + dy * dy);
    }
}

/* ---- course -> heading ---------------------------------------------------------------------- */
/* In place: CitySim course [deg, clockwise on screen] -> site heading [rad] in (-pi, pi]:
 * h = pi - mod(pi - (-(c * pi/180)), 2 pi), each operation as numpy's (radians, negative,
 * subtract, Python-style floating mod, subtract), so results are bit-identical to geo's. */
void fcsv_course_to_heading(double *a, int64_t n) {
    const double deg = 3.141592653589793238462643383279502884 / 180.0;
    const double pi = 3.141592653589793238462643383279502884, two_pi = 2.0 * pi;
    for (int64_t i = 0; i < n; i++) {
        double v = pi - (-(a[i] * deg));
        double m = fmod(v, two_pi);
        if (m != 0.0) {
            if ((two_pi < 0) != (m < 0)) m += two_pi;
        } else {
            m = copysign(0.0, two_pi);
        }
        a[i] = pi - m;
    }
}

/* ---- validation passes (no temporaries) ----------------------------------------------------- */
/* Number of values that are not finite. */
int64_t fcsv_count_nonfinite(const double *a, int64_t n) {
    int64_t bad = 0;
    for (int64_t i = 0; i < n; i++) bad += (a[i] - a[i] != 0.0);
    return bad;
}

/* Number of finite values that are not integers or lie outside [lo, hi]. */
int64_t fcsv_count_bad_integers(const double *a, int64_t n, double lo, double hi) {
    int64_t bad = 0;
    for (int64_t i = 0; i < n; i++) {
        const double v = a[i];
        if (v - v != 0.0) continue; /* not finite: reported as missing elsewhere */
        bad += (v < lo || v > hi || v != floor(v));
    }
    return bad;
}

/* seen[v] = 1 for every integer value 0 <= v <= maxv in a (others ignored). */
void fcsv_mark_values(const double *a, int64_t n, int64_t maxv, uint8_t *seen) {
    for (int64_t i = 0; i < n; i++) {
        const double v = a[i];
        if (v >= 0.0 && v <= (double)maxv) seen[(int64_t)v] = 1;
    }
}
