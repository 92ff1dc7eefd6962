/* Outward-rounded interval replay of a CasADi SX program, one box at a time (hocbf._interval_c).
 *
 * The same operations, in the same order and with the same widening as the NumPy evaluator of
 * hocbf/interval.py: every lower end moves down and every upper end up by |x| 2 k 2^-52 + 2 k 2^-1074 after an
 * operation that rounds (k = 1 for + - * / sqrt and x^2, k = 4 for the elementary functions), NaN means "no
 * enclosure" and propagates, a divisor containing 0 gives [-inf, inf]. Compile without -ffast-math and with
 * -ffp-contract=off (no fused multiply-add): each expression below is then evaluated as written, in IEEE-754
 * binary64 with round to nearest.
 *
 * Program: n_instr rows of four int32 (op, dst, a, b). CONST: a indexes consts; INPUT: a is the column of the
 * flattened input row; OUTPUT: dst is the work slot, a the column of the flattened output row. Other ops read
 * work slots a (and b) and write dst. Ops with SWITCH set in `track` mode also store their enclosure in the
 * next column of sw_lo/sw_hi and clear smooth[cell] where they may switch.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

enum {
    K_CONST = 0, K_INPUT, K_OUTPUT, K_NEG, K_TWICE, K_SQ, K_SQRT, K_EXP, K_LOG, K_LOG1P, K_SIN, K_COS, K_TAN,
    K_ATAN, K_TANH, K_SINH, K_ASINH, K_EXPM1, K_FABS, K_SIGN, K_INV, K_ASSIGN, K_ADD, K_SUB, K_MUL, K_DIV,
    K_FMIN, K_FMAX
};

static const double STEP = 0x1p-52, TINY = 0x1p-1074;
static const double MAX_PERIODIC = 0x1p20, PHASE_SLACK = 1e-9;

static double rel(int k) { return 2.0 * k * STEP; }
static double absd(int k) { return 2.0 * k * TINY; }
static double down(double x, int k) { return x - (fabs(x) * rel(k) + absd(k)); }
static double up(double x, int k) { return x + (fabs(x) * rel(k) + absd(k)); }
/* NumPy's minimum/maximum: NaN if either operand is NaN */
static double mn(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : (a < b ? a : b); }
static double mx(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : (a > b ? a : b); }

typedef struct { double lo, hi; } iv;

static iv widen(iv r, int k) { iv o = {down(r.lo, k), up(r.hi, k)}; return o; }
static iv clip(iv r, double lo, double hi) { iv o = {mx(r.lo, lo), mn(r.hi, hi)}; return o; }
static iv nan_iv(void) { iv o = {NAN, NAN}; return o; }

/* [min, max] of four products (or quotients) of interval ends, outward by one step, written to *lo and *hi. Plain
 * comparisons, so the loops around it vectorise; they are the exact hull unless one of the four is NaN (0 x inf, a
 * NaN operand), which shows in their sum: then 1 is returned and the caller redoes the box with the exact rule. */
static int hull4(double p1, double p2, double p3, double p4, double *lo, double *hi) {
    double l12 = p1 < p2 ? p1 : p2, l34 = p3 < p4 ? p3 : p4;
    double h12 = p1 > p2 ? p1 : p2, h34 = p3 > p4 ? p3 : p4;
    double sum = (p1 + p2) + (p3 + p4);
    *lo = down(l12 < l34 ? l12 : l34, 1);
    *hi = up(h12 > h34 ? h12 : h34, 1);
    return sum != sum;
}

static iv mul(iv a, iv b) {
    double p1 = a.lo * b.lo, p2 = a.lo * b.hi, p3 = a.hi * b.lo, p4 = a.hi * b.hi;
    iv o;
    o.lo = mn(mn(p1, p2), mn(p3, p4));
    if (!isnan(o.lo)) { o.hi = mx(mx(p1, p2), mx(p3, p4)); return o; }
    if (isnan(a.lo) || isnan(a.hi) || isnan(b.lo) || isnan(b.hi)) return nan_iv();
    o.lo = fmin(fmin(p1, p2), fmin(p3, p4));
    o.hi = fmax(fmax(p1, p2), fmax(p3, p4));
    if (isnan(o.lo)) { o.lo = 0.0; }
    if (isnan(o.hi)) { o.hi = 0.0; }
    return o;
}

static iv divide(iv a, iv b) {
    int zero = (b.lo <= 0) && (b.hi >= 0);
    double sl = zero ? 1.0 : b.lo, sh = zero ? 1.0 : b.hi;
    double q1 = a.lo / sl, q2 = a.lo / sh, q3 = a.hi / sl, q4 = a.hi / sh;
    iv o = {mn(mn(q1, q2), mn(q3, q4)), mx(mx(q1, q2), mx(q3, q4))};
    int undefined = isnan(a.lo) || isnan(a.hi) || isnan(b.lo) || isnan(b.hi);
    if (undefined) return nan_iv();
    if (zero || isnan(o.lo) || isnan(o.hi)) { o.lo = -INFINITY; o.hi = INFINITY; }
    return o;
}

static iv even(iv a, double (*fn)(double)) {
    double flo = fn(a.lo), fhi = fn(a.hi);
    iv o;
    o.hi = mx(flo, fhi);
    o.lo = (a.lo <= 0 && a.hi >= 0) ? fn(0.0) : mn(flo, fhi);
    return o;
}

static double square(double x) { return x * x; }

static iv monotone(iv a, double (*fn)(double), double lo_range, double hi_range) {
    iv r = {fn(a.lo), fn(a.hi)};
    return clip(widen(r, 4), lo_range, hi_range);
}

static int may_contain(double lo, double hi, double phase, double period) {
    return ceil((lo - phase) / period - PHASE_SLACK) <= floor((hi - phase) / period + PHASE_SLACK);
}

static int periodic_wide(double lo, double hi, double period) {
    return !(fabs(lo) <= MAX_PERIODIC) || !(fabs(hi) <= MAX_PERIODIC) || !(hi - lo < period);
}

static iv sin_cos(iv a, int is_cos) {
    const double two_pi = 2.0 * M_PI;
    double flo = is_cos ? cos(a.lo) : sin(a.lo), fhi = is_cos ? cos(a.hi) : sin(a.hi);
    iv r = {mn(flo, fhi), mx(flo, fhi)};
    r = widen(r, 4);
    int wide = periodic_wide(a.lo, a.hi, two_pi);
    double top = is_cos ? 0.0 : 0.5 * M_PI, bottom = is_cos ? M_PI : -0.5 * M_PI;
    if (wide || may_contain(a.lo, a.hi, top, two_pi)) r.hi = 1.0;
    if (wide || may_contain(a.lo, a.hi, bottom, two_pi)) r.lo = -1.0;
    if (isnan(a.lo) || isnan(a.hi)) return nan_iv();
    return clip(r, -1.0, 1.0);
}

static iv tangent(iv a) {
    int pole = periodic_wide(a.lo, a.hi, M_PI) || may_contain(a.lo, a.hi, 0.5 * M_PI, M_PI);
    iv r = {tan(a.lo), tan(a.hi)};
    r = widen(r, 4);
    if (pole) { r.lo = -INFINITY; r.hi = INFINITY; }
    if (isnan(a.lo) || isnan(a.hi)) return nan_iv();
    return r;
}

/* the domain test of hocbf/interval.py: outside, or (strict and partly outside) */
static int bad_domain(double lo, double hi, double lower, int strict, int open_lower) {
    int below = open_lower ? (lo <= lower) : (lo < lower);
    int outside = (hi < lower) || (lo > INFINITY) || (open_lower && hi <= lower);
    int partial = below || (hi > INFINITY);
    return outside || (strict && partial);
}

static iv square_root(iv a, int strict) {
    int bad = bad_domain(a.lo, a.hi, 0.0, strict, 0);
    iv r = {sqrt(mx(a.lo, 0.0)), sqrt(mx(a.hi, 0.0))};
    r = clip(widen(r, 1), 0.0, INFINITY);
    return bad ? nan_iv() : r;
}

static iv log_like(iv a, int strict, int one_plus) {
    double pole = one_plus ? -1.0 : 0.0;
    int bad = bad_domain(a.lo, a.hi, pole, strict, 1);
    double l = mx(a.lo, pole), h = mx(a.hi, pole);
    iv r = {one_plus ? log1p(l) : log(l), one_plus ? log1p(h) : log(h)};
    r = widen(r, 4);
    if (a.lo <= pole) r.lo = -INFINITY;
    return bad ? nan_iv() : r;
}

static double sign_of(double x) { return isnan(x) ? x : (x > 0) - (x < 0); }

static const double HALF_PI_HI = 1.5707963267948968;   /* nextafter(pi / 2, 4) */

#define CHUNK 128

int hocbf_interval_run(int64_t n_cells, int64_t n_instr, const int32_t *code, const double *consts,
                       int64_t n_work, int64_t n_in, const double *in_lo, const double *in_hi, int64_t n_out,
                       double *out_lo, double *out_hi, int strict, int track, const uint8_t *switching,
                       int64_t n_sw, double *sw_lo, double *sw_hi, uint8_t *smooth) {
    /* boxes in chunks of CHUNK, instruction by instruction: the dispatch is paid once per chunk and the loops
       over the chunk's boxes are simple enough to vectorise */
    size_t slots = (size_t)(n_work > 0 ? n_work : 1);
    double *wl = (double *)malloc(sizeof(double) * slots * CHUNK);
    double *wh = (double *)malloc(sizeof(double) * slots * CHUNK);
    if (!wl || !wh) { free(wl); free(wh); return 1; }
    for (int64_t c0 = 0; c0 < n_cells; c0 += CHUNK) {
        int m = (int)((n_cells - c0) < CHUNK ? (n_cells - c0) : CHUNK);
        int64_t s = 0;
        uint8_t ok[CHUNK];
        for (int i = 0; i < m; ++i) ok[i] = 1;
        for (int64_t k = 0; k < n_instr; ++k) {
            const int32_t *ins = code + 4 * k;
            int32_t op = ins[0], ia = ins[2], ib = ins[3];
            double *rl = wl + (size_t)ins[1] * CHUNK, *rh = wh + (size_t)ins[1] * CHUNK;
            const double *al = wl + (size_t)(op > K_OUTPUT ? ia : 0) * CHUNK, *ah = wh + (size_t)(op > K_OUTPUT ? ia : 0) * CHUNK;
            const double *bl = wl + (size_t)(op >= K_ADD ? ib : 0) * CHUNK, *bh = wh + (size_t)(op >= K_ADD ? ib : 0) * CHUNK;
            double tl[CHUNK], th[CHUNK];
            if (track && switching[k]) {          /* only sign is compiled among the switching operations */
                for (int i = 0; i < m; ++i)
                    if (!((al[i] > 0) || (ah[i] < 0) || ((al[i] == 0) && (ah[i] == 0)))) ok[i] = 0;
            }
            switch (op) {
            case K_CONST: for (int i = 0; i < m; ++i) { tl[i] = th[i] = consts[ia]; } break;
            case K_INPUT:
                for (int i = 0; i < m; ++i) { tl[i] = in_lo[(c0 + i) * n_in + ia]; th[i] = in_hi[(c0 + i) * n_in + ia]; }
                break;
            case K_OUTPUT:
                for (int i = 0; i < m; ++i) { out_lo[(c0 + i) * n_out + ia] = rl[i]; out_hi[(c0 + i) * n_out + ia] = rh[i]; }
                continue;
            case K_NEG: for (int i = 0; i < m; ++i) { tl[i] = -ah[i]; th[i] = -al[i]; } break;
            case K_TWICE: for (int i = 0; i < m; ++i) { tl[i] = down(2.0 * al[i], 1); th[i] = up(2.0 * ah[i], 1); } break;
            case K_ADD: for (int i = 0; i < m; ++i) { tl[i] = down(al[i] + bl[i], 1); th[i] = up(ah[i] + bh[i], 1); } break;
            case K_SUB: for (int i = 0; i < m; ++i) { tl[i] = down(al[i] - bh[i], 1); th[i] = up(ah[i] - bl[i], 1); } break;
            case K_FMIN: for (int i = 0; i < m; ++i) { tl[i] = mn(al[i], bl[i]); th[i] = mn(ah[i], bh[i]); } break;
            case K_FMAX: for (int i = 0; i < m; ++i) { tl[i] = mx(al[i], bl[i]); th[i] = mx(ah[i], bh[i]); } break;
            case K_MUL: {
                int slow = 0;
                for (int i = 0; i < m; ++i)
                    slow |= hull4(al[i] * bl[i], al[i] * bh[i], ah[i] * bl[i], ah[i] * bh[i], &tl[i], &th[i]);
                if (slow) for (int i = 0; i < m; ++i) {
                    iv a = {al[i], ah[i]}, b = {bl[i], bh[i]};
                    iv r = widen(mul(a, b), 1);
                    tl[i] = r.lo; th[i] = r.hi;
                }
                break;
            }
            case K_DIV: {
                int slow = 0;
                for (int i = 0; i < m; ++i)         /* a divisor away from 0: the four quotients */
                    slow |= hull4(al[i] / bl[i], al[i] / bh[i], ah[i] / bl[i], ah[i] / bh[i], &tl[i], &th[i])
                            | !((bl[i] > 0) | (bh[i] < 0));
                if (slow) for (int i = 0; i < m; ++i) {
                    iv a = {al[i], ah[i]}, b = {bl[i], bh[i]};
                    iv r = widen(divide(a, b), 1);
                    tl[i] = r.lo; th[i] = r.hi;
                }
                break;
            }
            default:
                for (int i = 0; i < m; ++i) {
                    iv a = {al[i], ah[i]}, r;
                    switch (op) {
                    case K_SQ: r = clip(widen(even(a, square), 1), 0.0, INFINITY); break;
                    case K_SQRT: r = square_root(a, strict); break;
                    case K_EXP: r = monotone(a, exp, 0.0, INFINITY); break;
                    case K_LOG: r = log_like(a, strict, 0); break;
                    case K_LOG1P: r = log_like(a, strict, 1); break;
                    case K_SIN: r = sin_cos(a, 0); break;
                    case K_COS: r = sin_cos(a, 1); break;
                    case K_TAN: r = tangent(a); break;
                    case K_ATAN: r = monotone(a, atan, -HALF_PI_HI, HALF_PI_HI); break;
                    case K_TANH: r = monotone(a, tanh, -1.0, 1.0); break;
                    case K_SINH: r = monotone(a, sinh, -INFINITY, INFINITY); break;
                    case K_ASINH: r = monotone(a, asinh, -INFINITY, INFINITY); break;
                    case K_EXPM1: r = monotone(a, expm1, -1.0, INFINITY); break;
                    case K_FABS: r = even(a, fabs); break;
                    case K_SIGN: r.lo = sign_of(a.lo); r.hi = sign_of(a.hi); break;
                    case K_INV: { iv one = {1.0, 1.0}; r = widen(divide(one, a), 1); break; }
                    case K_ASSIGN: r = a; break;
                    default: free(wl); free(wh); return 2;
                    }
                    tl[i] = r.lo; th[i] = r.hi;
                }
            }
            if (track && switching[k]) {
                for (int i = 0; i < m; ++i) { sw_lo[(c0 + i) * n_sw + s] = tl[i]; sw_hi[(c0 + i) * n_sw + s] = th[i]; }
                ++s;
            }
            for (int i = 0; i < m; ++i) { rl[i] = tl[i]; rh[i] = th[i]; }
        }
        if (track) for (int i = 0; i < m; ++i) smooth[c0 + i] = ok[i];
    }
    free(wl);
    free(wh);
    return 0;
}

/* Outward-rounded sum over the last axis of intervals [alo, ahi] times numbers x (hocbf.interval.scaled_total):
 * each term is [min(alo x, ahi x), max(alo x, ahi x)], the terms are added left to right and each end moves by
 * (k + 1) 2^-52 sum |term| + 4 k 2^-1074 once. The operands are strided views (strides in doubles, 0 where
 * broadcast) of shape `shape` (ndim <= 8, the summed axis last); the outputs are contiguous over the other axes.
 * Returns 0, or 1 for more than 8 axes. */
int hocbf_interval_scaled_total(int64_t ndim, const int64_t *shape, const double *alo, const int64_t *salo,
                                const double *ahi, const int64_t *sahi, const double *x, const int64_t *sx,
                                double *out_lo, double *out_hi)
{
    if (ndim < 1 || ndim > 8)
        return 1;
    int64_t outer = 1, idx[8] = {0};
    for (int64_t d = 0; d < ndim - 1; d++)
        outer *= shape[d];
    const int64_t k = shape[ndim - 1], last = ndim - 1;
    const double gamma = (double)(k + 1) * STEP, floor_ = 4.0 * (double)k * TINY;
    int64_t oa = 0, ob = 0, ox = 0;            /* offsets of the current outer index */
    for (int64_t o = 0; o < outer; o++) {
        double slo = 0.0, shi = 0.0, alo_sum = 0.0, ahi_sum = 0.0;
        for (int64_t j = 0; j < k; j++) {
            double xv = x[ox + j * sx[last]];
            double p = alo[oa + j * salo[last]] * xv, q = ahi[ob + j * sahi[last]] * xv;
            double lo = mn(p, q), hi = mx(p, q);
            slo = j ? slo + lo : lo;
            shi = j ? shi + hi : hi;
            alo_sum = j ? alo_sum + fabs(lo) : fabs(lo);
            ahi_sum = j ? ahi_sum + fabs(hi) : fabs(hi);
        }
        out_lo[o] = slo - (gamma * alo_sum + floor_);
        out_hi[o] = shi + (gamma * ahi_sum + floor_);
        for (int64_t d = ndim - 2; d >= 0; d--) {          /* odometer over the outer axes */
            if (++idx[d] < shape[d]) {
                oa += salo[d]; ob += sahi[d]; ox += sx[d];
                break;
            }
            oa -= salo[d] * (shape[d] - 1); ob -= sahi[d] * (shape[d] - 1); ox -= sx[d] * (shape[d] - 1);
            idx[d] = 0;
        }
    }
    return 0;
}
