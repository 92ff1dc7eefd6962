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
