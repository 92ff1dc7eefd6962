/* Exact two-control QPs, one instance at a time: the forward pass of hocbf/qp/planar.py in C.
 *
 * Same method and selection rule (see planar.py and exact.py): whiten with the closed-form 2x2 Cholesky factor,
 * enumerate the candidates (unconstrained point, projection onto each row, each vertex of two rows), keep those
 * that are primal feasible to the relative tolerance and dual feasible, prefer the cleanest (4-ulp bins of the
 * worst row excess, up to 16 ulps), then the lowest index (smallest active set). Rows that are zero after
 * whitening or have an infinite right-hand side are absent; a zero row with h < 0 is infeasible. Each row is
 * normalised by its own norm and tested against its own rounding scale at the candidate, |a_k| MX + |b_k| MY + |c_k|
 * with (MX, MY) the magnitudes of the terms the candidate is built from. A tol looser than the default 1000 eps
 * loosens that primal test only: the dual and degeneracy tests stay at min(tol, 1000 eps).
 *
 * Layout: doubles, row-major, contiguous. H (nH x 2 x 2), G (nG x m x 2), h (nh x m) with nX in {1, B}
 * (strides 0 or full); F (B x 2). identity != 0 ignores H. Work buffer: 9 * m doubles.
 * Outputs: u (B x 2), lam (B x m), idx (B x 2, int64), slot (B x 2, uint8: active slot is real),
 * feasible (B, uint8), rows (B x 6: a1 k1, b1 k1, a2 k2, b2 k2, n1, n2), factor (nH x 3: l11, l21, l22),
 * pd (nH, uint8). Returns 0.
 *
 * hocbf_planar_fast is the fast path of hocbf/qp/solve.py in one call: the input check, this solve, the final
 * check and the active rows (qp_checks.c is built first into the same library).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <float.h>

#define TIE_ULPS 16.0


typedef struct {            /* the whitened polygon of one instance */
    int64_t m;
    const double *a, *b, *c, *use;
    double x0, y0, tol;
    int64_t C;              /* number of candidates */
} Polygon;

typedef struct {            /* running selection over the candidates */
    double best_key, best_least, best_close;
    int64_t best, least, closest;
    double bX, bY, lX, lY, cX, cY;
    int any_p;
} Pick;

static double norm2(double x, double y) { return sqrt(x * x + y * y); }

/* max and min for the hot loops (fmax and fmin are library calls without -ffast-math): the larger, resp. smaller,
 * of a and b, and b when a is NaN (as fmax and fmin); b is never NaN where they are used */
static inline double larger(double a, double b) { return a > b ? a : b; }
static inline double smaller(double a, double b) { return a < b ? a : b; }

/* Candidate number `cand` at (X, Y): primal check against every usable row, then the selection rule. In the
 * first pass (`full` = 0) only dual-feasible candidates are considered: the choice is among them whenever one of
 * them is clean; otherwise the second pass (`full` = 1) sees every candidate for the fallbacks. */
static inline void consider(Pick *s, const Polygon *g, int64_t cand, double X, double Y, double MX, double MY, int valid,
                     int dual, int full)
{
    const double eps = DBL_EPSILON;
    if (!valid || (!full && !dual)) return;
    /* each row relative to its own rounding scale |a_k| MX + |b_k| MY + |c_k|; a row that holds (excess <= 0)
     * neither rejects the candidate nor changes its bin (bin 0), so only excesses > 0 are divided, and the first
     * one beyond tol rejects the candidate */
    double rel = -INFINITY;
    for (int64_t k = 0; k < g->m; ++k) {
        const double e = g->a[k] * X + g->b[k] * Y - g->c[k];
        if (g->use[k] == 0.0 || e <= 0.0) continue;
        const double q = e / larger(fabs(g->a[k]) * MX + fabs(g->b[k]) * MY + fabs(g->c[k]), DBL_MIN);
        if (!(q <= g->tol)) return;
        if (q > rel) rel = q;
    }
    s->any_p = 1;
    if (dual) {
        if (rel <= TIE_ULPS * eps) {
            /* floor of a number in [0, TIE_ULPS / 4] (rel <= TIE_ULPS eps here) */
            double bin = (double)(int64_t)(larger(rel, 0.0) * (0.25 / eps));
            double key = bin * (double)g->C + (double)cand;
            if (key < s->best_key) s->best_key = key, s->best = cand, s->bX = X, s->bY = Y;
        }
        if (rel < s->best_least) s->best_least = rel, s->least = cand, s->lX = X, s->lY = Y;
    }
    if (!full) return;      /* the fallbacks are only read after the second pass, which sees every candidate */
    double dist = norm2(X - g->x0, Y - g->y0);
    if (dist < s->best_close) s->best_close = dist, s->closest = cand, s->cX = X, s->cY = Y;
}

/* Whether the pick is final: a clean candidate (bin 0) is chosen, and every later one has a larger key (its
 * index, or a bin of at least 1), so the rest of the pass cannot change the choice (nor are the fallbacks read) */
static inline int clean(const Pick *s, const Polygon *g) { return s->best_key < (double)g->C; }

int hocbf_planar_solve(int64_t B, int64_t m, const double *H, int64_t nH, int identity, const double *F,
                       const double *G, int64_t nG, const double *h, int64_t nh, double tol, double *work,
                       double *u, double *lam, int64_t *idx, uint8_t *slot, uint8_t *feasible, double *rows,
                       double *factor, uint8_t *pd)
{
    double *a = work, *b = work + m, *c = work + 2 * m, *n = work + 3 * m, *r = work + 4 * m;
    double *wa = work + 5 * m, *wb = work + 6 * m, *t = work + 7 * m, *use = work + 8 * m;
    const double rt = fmin(tol, 1000.0 * DBL_EPSILON);   /* dual and degeneracy tests: _whiten.rounding_tol */
    for (int64_t k = 0; k < nH; ++k) {
        double l11 = 1.0, l21 = 0.0, l22 = 1.0;
        int ok = 1;
        if (!identity) {
            const double *Hk = H + 4 * k;
            double h00 = Hk[0], h11 = Hk[3], h10 = 0.5 * (Hk[2] + Hk[1]);
            l11 = sqrt(h00);
            l21 = h10 / l11;
            double d = h11 - l21 * l21;
            ok = (d > 1e-14 * fmax(h00, h11)) && (h00 > 0);
            l22 = sqrt(d);
        }
        factor[3 * k] = l11, factor[3 * k + 1] = l21, factor[3 * k + 2] = l22;
        pd[k] = (uint8_t)ok;
    }
    for (int64_t e = 0; e < B; ++e) {
        const int64_t kH = nH == 1 ? 0 : e;
        const double l11 = factor[3 * kH], l21 = factor[3 * kH + 1], l22 = factor[3 * kH + 2];
        const double *Ge = G + (nG == 1 ? 0 : e * 2 * m), *he = h + (nh == 1 ? 0 : e * m);
        /* H = I: the factor is the identity and its divisions are skipped (they would be exact) */
        const double x0 = identity ? -F[2 * e] : -F[2 * e] / l11;
        const double y0 = identity ? -F[2 * e + 1] : -(F[2 * e + 1] + l21 * x0) / l22;
        const double n0 = norm2(x0, y0);
        int zero_bad = 0;
        for (int64_t k = 0; k < m; ++k) {
            wa[k] = identity ? Ge[2 * k] : Ge[2 * k] / l11;
            wb[k] = identity ? Ge[2 * k + 1] : (Ge[2 * k + 1] - l21 * wa[k]) / l22;
            n[k] = norm2(wa[k], wb[k]);
            int nonzero = n[k] > DBL_MIN;   /* each row is normalised by its own norm: only zero rows drop out */
            use[k] = nonzero && isfinite(he[k]);
            if (!nonzero && he[k] < 0.0) zero_bad = 1;
            if (!nonzero) n[k] = 1.0;
            const double inv = use[k] ? 1.0 / n[k] : 0.0;   /* one division per row, as planar.py whitens */
            a[k] = wa[k] * inv;
            b[k] = wb[k] * inv;
            c[k] = use[k] ? he[k] * inv : 0.0;
            r[k] = a[k] * x0 + b[k] * y0 - c[k];
            t[k] = a[k] * y0 - b[k] * x0;   /* coordinate of v0 along line k */
        }
        /* the candidates in index order: 0 = v0, 1..m = single rows, then the pairs i < j row by row */
        Pick pick;
        const Polygon poly = {m, a, b, c, use, x0, y0, tol, 1 + m + m * (m - 1) / 2};
        for (int full = 0; full < 2; ++full) {
            Pick fresh = {INFINITY, INFINITY, INFINITY, -1, -1, -1, x0, y0, x0, y0, x0, y0, 0};
            pick = fresh;
            int64_t cand = 0;
            consider(&pick, &poly, cand++, x0, y0, fabs(x0), fabs(y0), 1, 1, full);
            for (int64_t i = 0; i < m && !clean(&pick, &poly); ++i)
                consider(&pick, &poly, cand++, c[i] * a[i] - t[i] * b[i], c[i] * b[i] + t[i] * a[i],
                         fabs(c[i] * a[i]) + fabs(t[i] * b[i]), fabs(c[i] * b[i]) + fabs(t[i] * a[i]), use[i] != 0.0,
                         r[i] >= -rt * (n0 + fabs(c[i])), full);
            for (int64_t i = 0; i < m && !clean(&pick, &poly); ++i)
                for (int64_t j = i + 1; j < m && !clean(&pick, &poly); ++j) {
                    double det = a[i] * b[j] - b[i] * a[j], K = a[i] * a[j] + b[i] * b[j];
                    int valid = use[i] != 0.0 && use[j] != 0.0 && fabs(det) > rt;
                    double lo = smaller(r[j] - K * r[i], r[i] - K * r[j]);
                    int dual = lo >= -rt * (n0 + fabs(c[i]) + fabs(c[j])) * fabs(det);
                    if (!valid || (!full && !dual)) { ++cand; continue; }
                    double t = (c[j] - K * c[i]) / det;
                    consider(&pick, &poly, cand++, c[i] * a[i] - t * b[i], c[i] * b[i] + t * a[i],
                             fabs(c[i] * a[i]) + fabs(t * b[i]), fabs(c[i] * b[i]) + fabs(t * a[i]), valid, dual, full);
                }
            if (pick.best >= 0) break;
        }
        const int64_t best = pick.best, least = pick.least, closest = pick.closest;
        const double bX = pick.bX, bY = pick.bY, lX = pick.lX, lY = pick.lY, cX = pick.cX, cY = pick.cY;
        const int any_p = pick.any_p;
        int64_t choice = best >= 0 ? best : (least >= 0 ? least : (closest >= 0 ? closest : 0));
        double vx = best >= 0 ? bX : (least >= 0 ? lX : cX), vy = best >= 0 ? bY : (least >= 0 ? lY : cY);
        const int feas = any_p && !zero_bad;
        /* active slots of the choice */
        int64_t i1 = 0, i2 = 0;
        if (choice >= 1 && choice <= m) i1 = choice - 1;
        else if (choice > m) {
            int64_t p = choice - 1 - m;
            for (i1 = 0; p >= m - 1 - i1; ++i1) p -= m - 1 - i1;
            i2 = i1 + 1 + p;
        }
        const int k1 = choice >= 1 && feas, k2 = choice > m && feas;
        double *lam_e = lam + e * m;
        for (int64_t k = 0; k < m; ++k) lam_e[k] = 0.0;
        if (!k1) vx = x0, vy = y0;
        if (k1 && !k2) lam_e[i1] = r[i1] / n[i1];
        if (k2) {
            double det = a[i1] * b[i2] - b[i1] * a[i2], K = a[i1] * a[i2] + b[i1] * b[i2];
            double inv = 1.0 / (det * det);
            lam_e[i1] = (r[i1] - K * r[i2]) * inv / n[i1];
            lam_e[i2] = (r[i2] - K * r[i1]) * inv / n[i2];
        }
        double u1 = vy / l22;
        u[2 * e] = identity ? vx : (vx - l21 * u1) / l11;
        u[2 * e + 1] = identity ? vy : u1;
        idx[2 * e] = i1, idx[2 * e + 1] = i2;
        slot[2 * e] = (uint8_t)k1, slot[2 * e + 1] = (uint8_t)k2;
        feasible[e] = (uint8_t)feas;
        double *re = rows + 6 * e;
        re[0] = m && k1 ? a[i1] : 0.0, re[1] = m && k1 ? b[i1] : 0.0;
        re[2] = m && k2 ? a[i2] : 0.0, re[3] = m && k2 ? b[i2] : 0.0;
        re[4] = m ? n[i1] : 1.0, re[5] = m ? n[i2] : 1.0;
    }
    return 0;
}

/* Backward pass of one batch (planar.py: planar_backward): per-instance gradients of L with respect to H, F, G, h
 * given grad_u = dL/du, at the solution written by hocbf_planar_solve (solved[e] = 0 gives instance e no gradient).
 * Outputs gH (oH x 2 x 2), gF (B x 2), gG (oG x m x 2), gh (oh x m), with oX = B (per instance) or 1 (the sum over
 * the batch). */
int hocbf_planar_backward(int64_t B, int64_t m, const double *factor, int64_t nH, int identity, const double *u,
                          const double *lam, const int64_t *idx, const uint8_t *slot, const uint8_t *solved,
                          const double *rows, const double *grad_u, double *gH, double *gF, double *gG,
                          double *gh, int64_t oH, int64_t oG, int64_t oh)
{
    /* oX = 1: the input is shared by the batch and gets the sum of the per-instance gradients (in instance order) */
    if (oH == 1) for (int64_t i = 0; i < 4; ++i) gH[i] = 0.0;
    if (oG == 1) for (int64_t i = 0; i < 2 * m; ++i) gG[i] = 0.0;
    if (oh == 1) for (int64_t i = 0; i < m; ++i) gh[i] = 0.0;
    for (int64_t e = 0; e < B; ++e) {
        const int64_t kH = nH == 1 ? 0 : e;
        const double l11 = factor[3 * kH], l21 = factor[3 * kH + 1], l22 = factor[3 * kH + 2];
        if (!solved[e]) {                     /* no gradient: zeros, nothing added to a sum */
            gF[2 * e] = gF[2 * e + 1] = 0.0;
            if (oH != 1) for (int64_t i = 0; i < 4; ++i) gH[4 * e + i] = 0.0;
            if (oG != 1) for (int64_t i = 0; i < 2 * m; ++i) gG[2 * m * e + i] = 0.0;
            if (oh != 1) for (int64_t i = 0; i < m; ++i) gh[m * e + i] = 0.0;
            continue;
        }
        const double g0 = grad_u[2 * e], g1 = grad_u[2 * e + 1];
        const double y0 = identity ? g0 : g0 / l11;
        const double y1 = identity ? g1 : (g1 - l21 * y0) / l22;
        const double *re = rows + 6 * e;
        const double a1 = re[0], b1 = re[1], a2 = re[2], b2 = re[3], n1 = re[4], n2 = re[5];
        const int k1 = slot[2 * e], k2 = slot[2 * e + 1], one = k1 && !k2;
        const double s = a1 * y0 + b1 * y1;
        double dl1 = 0.0, dl2 = 0.0, p0 = 0.0, p1 = 0.0;
        if (k2) {                     /* a vertex: dx = 0, W_A^T dl = -y (Cramer) */
            const double det = a1 * b2 - b1 * a2;
            dl1 = (y1 * a2 - y0 * b2) / det;
            dl2 = (y0 * b1 - y1 * a1) / det;
        } else if (one) {             /* one row: project y on its line */
            dl1 = -s;
            p0 = y0 - s * a1, p1 = y1 - s * b1;
        } else {
            p0 = y0, p1 = y1;
        }
        const double dx1 = identity ? -p1 : -p1 / l22;
        const double dx0 = identity ? -p0 : -(p0 + l21 * dx1) / l11;
        const double u0 = u[2 * e], u1 = u[2 * e + 1];
        double *ghe = gh + (oh == 1 ? 0 : e * m), *gGe = gG + (oG == 1 ? 0 : e * 2 * m);
        const double *lam_e = lam + e * m;
        const int64_t i1 = k1 ? idx[2 * e] : -1, i2 = k2 ? idx[2 * e + 1] : -1;
        const double h1 = 0.0 - dl1 / n1, h2 = 0.0 - dl2 / n2;
        for (int64_t k = 0; k < m; ++k) {    /* grad_G = dlam u^T + lam dx^T with dlam = -grad_h */
            const double ghk = k == i1 ? h1 : (k == i2 ? h2 : 0.0);
            const double g0k = -ghk * u0 + lam_e[k] * dx0, g1k = -ghk * u1 + lam_e[k] * dx1;
            if (oh == 1) ghe[k] += ghk; else ghe[k] = ghk;
            if (oG == 1) gGe[2 * k] += g0k, gGe[2 * k + 1] += g1k; else gGe[2 * k] = g0k, gGe[2 * k + 1] = g1k;
        }
        gF[2 * e] = dx0, gF[2 * e + 1] = dx1;
        const double h00 = dx0 * u0, h11 = dx1 * u1, h01 = 0.5 * (dx0 * u1 + dx1 * u0);
        double *gHe = gH + (oH == 1 ? 0 : 4 * e);
        if (oH == 1) gHe[0] += h00, gHe[1] += h01, gHe[2] += h01, gHe[3] += h11;
        else gHe[0] = h00, gHe[1] = gHe[2] = h01, gHe[3] = h11;
    }
    return 0;
}

/* The fast path of hocbf/qp/solve.py for two controls (arguments as hocbf_planar_solve): the input check
 * (hocbf_qp_unclean), the solve, then per instance the active rows (active, B x m, uint8) and the final check
 * (verified_one at check_tol, the solve's tol in every call but a test's): ok (B, uint8) marks the verified
 * optima. Returns -1 when an input is not clean (nothing is solved), -2 when an H is not positive definite, else
 * the number of instances that are not verified optima (infeasible, or failing the check). */
int64_t hocbf_planar_fast(int64_t B, int64_t m, const double *H, int64_t nH, int identity, const double *F,
                          const double *G, int64_t nG, const double *h, int64_t nh, double tol, double check_tol,
                          double *work, double *u, double *lam, int64_t *idx, uint8_t *slot, uint8_t *feasible,
                          double *rows, double *factor, uint8_t *pd, uint8_t *active, uint8_t *ok)
{
    if (hocbf_qp_unclean(B, 2, m, H, nH, identity, F, G, nG, h, nh)) return -1;
    hocbf_planar_solve(B, m, H, nH, identity, F, G, nG, h, nh, tol, work, u, lam, idx, slot, feasible, rows,
                       factor, pd);
    for (int64_t k = 0; k < nH; ++k) if (!pd[k]) return -2;
    int64_t others = 0;
    for (int64_t e = 0; e < B; ++e) {
        uint8_t *a = active + e * m;
        for (int64_t k = 0; k < m; ++k) a[k] = 0;
        if (slot[2 * e]) a[idx[2 * e]] = 1;
        if (slot[2 * e + 1]) a[idx[2 * e + 1]] = 1;
        ok[e] = feasible[e] && verified_one(e, 2, m, H, nH, identity, F, G, nG, h, nh, u, check_tol);
        others += !ok[e];
    }
    return others;
}
