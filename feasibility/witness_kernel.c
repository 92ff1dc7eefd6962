/* Vertex enumeration of small LPs  max t  s.t.  G v <= h  (v = (u, t), d = q + 1 in {2, 3}), one instance at a time:
 * the method of feasibility/lp.py (_enumerate) in C, with its formulas in its order of operations.
 *
 * For each active set S (d constraints): Cramer's rule on G_S v = h_S (for d = 3 with the cross products of the
 * rows, as numpy.cross), regular when |det| > 1e-12 max(prod_{k in S} |G_k|, 1e-300); feasible when every
 * residual G_j v - h_j <= 1e-9 (1 + |h_j| + |G_j| |v|). The largest feasible t wins, the first among equals.
 *
 * Layout: doubles, row-major, contiguous. G (n x m x d), h (n x m), subsets (C x d, int64).
 * Outputs: t (n; -inf where no vertex is feasible), v (n x d; NaN there), best (n, int64: the winning subset, 0
 * where none). Returns 0, or 1 for a size it does not handle (d outside {2, 3}, more than 64 constraints).
 */
#include <math.h>
#include <stdint.h>

#define REL_TOL 1e-9

static void solve2(const double *g0, const double *g1, double b0, double b1, double *det, double *v)
{
    double a = g0[0], bb = g0[1], c = g1[0], e = g1[1];
    double D = a * e - bb * c;
    double safe = D != 0.0 ? D : 1.0;
    v[0] = (b0 * e - bb * b1) / safe;
    v[1] = (a * b1 - c * b0) / safe;
    *det = D;
}

static void cross(const double *a, const double *b, double *out)
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static void solve3(const double *g0, const double *g1, const double *g2, double b0, double b1, double b2,
                   double *det, double *v)
{
    double c0[3], c1[3], c2[3];
    cross(g1, g2, c0);
    cross(g2, g0, c1);
    cross(g0, g1, c2);
    double D = g0[0] * c0[0] + g0[1] * c0[1] + g0[2] * c0[2];
    double safe = D != 0.0 ? D : 1.0;
    for (int i = 0; i < 3; i++)
        v[i] = (c0[i] * b0 + c1[i] * b1 + c2[i] * b2) / safe;
    *det = D;
}

int hocbf_lp_enumerate(int64_t n, int64_t m, int64_t d, const double *G, const double *h, int64_t C,
                       const int64_t *subsets, double *t_out, double *v_out, int64_t *best_out)
{
    if ((d != 2 && d != 3) || m > 64)
        return 1;
    double norms[64];
    for (int64_t i = 0; i < n; i++) {
        const double *Gi = G + i * m * d, *hi = h + i * m;
        double best_t = -INFINITY, best_v[3] = {NAN, NAN, NAN};
        int64_t best = 0;
        int have = 0;
        for (int64_t j = 0; j < m; j++) {
            double s = 0.0;
            for (int64_t k = 0; k < d; k++)
                s += Gi[j * d + k] * Gi[j * d + k];
            norms[j] = sqrt(s);
        }
        for (int64_t s = 0; s < C; s++) {
            const int64_t *S = subsets + s * d;
            double det, v[3], prod = 1.0;
            for (int64_t k = 0; k < d; k++)
                prod *= norms[S[k]];
            if (d == 2)
                solve2(Gi + S[0] * d, Gi + S[1] * d, hi[S[0]], hi[S[1]], &det, v);
            else
                solve3(Gi + S[0] * d, Gi + S[1] * d, Gi + S[2] * d, hi[S[0]], hi[S[1]], hi[S[2]], &det, v);
            if (!(fabs(det) > 1e-12 * (prod > 1e-300 ? prod : 1e-300)))
                continue;
            double vv = 0.0;
            for (int64_t k = 0; k < d; k++)
                vv += v[k] * v[k];
            double vnorm = sqrt(vv);
            int feasible = 1;
            for (int64_t j = 0; j < m && feasible; j++) {
                double r = 0.0;
                for (int64_t k = 0; k < d; k++)
                    r += v[k] * Gi[j * d + k];
                r -= hi[j];
                double scale = 1.0 + fabs(hi[j]) + norms[j] * vnorm;
                feasible = r <= REL_TOL * scale;
            }
            if (feasible && (!have || v[d - 1] > best_t)) {
                have = 1;
                best_t = v[d - 1];
                best = s;
                for (int64_t k = 0; k < d; k++)
                    best_v[k] = v[k];
            }
        }
        t_out[i] = best_t;
        best_out[i] = best;
        for (int64_t k = 0; k < d; k++)
            v_out[i * d + k] = isfinite(best_t) ? best_v[k] : NAN;
    }
    return 0;
}

/* The S-procedure multipliers' heuristic of feasibility.claims (Feasible._multipliers), cell by cell: for each row
 * r and psi p, the least-squares multiplier cand = max(0, <g_r, g_p>_w / <g_p, g_p>_w) (w = rad^2; 0 where the
 * denominator is not > 0 or the ratio is not finite) and the estimate of the row's lower bound after cancelling
 * cand psi_p, est = r_m - cand psi_m - sum_k |g_r - cand g_p| rad; the best psi (first among equals) is used when
 * its estimate beats the row's own, r_m - sum_k |g_r| rad. Sums run left to right. A NaN estimate makes no
 * multiplier (as numpy.argmax, which stops at the first NaN).
 *
 * Layout: doubles, row-major, contiguous. g_row (B x R x K), g_psi (B x P x K), rad (B x K), r_m (B x R),
 * psi_m (B x P). Output: lam (B x R x P), zero but for the chosen entries. Returns 0. */
int hocbf_multipliers(int64_t B, int64_t R, int64_t P, int64_t K, const double *g_row, const double *g_psi,
                      const double *rad, const double *r_m, const double *psi_m, double *lam)
{
    for (int64_t b = 0; b < B; b++) {
        const double *gp = g_psi + b * P * K, *rd = rad + b * K;
        for (int64_t r = 0; r < R; r++) {
            const double *gr = g_row + (b * R + r) * K;
            double *out = lam + (b * R + r) * P;
            double rm = r_m[b * R + r], base = 0.0;
            for (int64_t p = 0; p < P; p++)
                out[p] = 0.0;
            for (int64_t k = 0; k < K; k++)
                base = k ? base + fabs(gr[k]) * rd[k] : fabs(gr[k]) * rd[k];
            base = rm - base;
            double best_est = -INFINITY, best_cand = 0.0;
            int64_t best = -1;
            int nan_seen = 0;
            for (int64_t p = 0; p < P && !nan_seen; p++) {
                const double *g = gp + p * K;
                double num = 0.0, den = 0.0, left = 0.0;
                for (int64_t k = 0; k < K; k++) {
                    double w = rd[k] * rd[k];
                    num = k ? num + gr[k] * w * g[k] : gr[k] * w * g[k];
                    den = k ? den + g[k] * g[k] * w : g[k] * g[k] * w;
                }
                double cand = 0.0;
                if (den > 0.0) {
                    double ratio = num / den;
                    cand = isnan(ratio) ? 0.0 : (ratio > 0.0 ? ratio : 0.0);
                    if (isinf(cand))
                        cand = 0.0;
                }
                for (int64_t k = 0; k < K; k++)
                    left = k ? left + fabs(gr[k] - cand * g[k]) * rd[k] : fabs(gr[k] - cand * g[k]) * rd[k];
                double est = rm - cand * psi_m[b * P + p] - left;
                if (isnan(est))
                    nan_seen = 1;
                else if (best < 0 || est > best_est) {
                    best = p;
                    best_est = est;
                    best_cand = cand;
                }
            }
            if (!nan_seen && best >= 0 && best_est > base)
                out[best] = best_cand;
        }
    }
    return 0;
}
