/* The input and final checks of hocbf/qp/solve.py in C, shared by the compiled QP kernels: this file is built
 * first into each of their libraries (general_kernel.c, planar_kernel.c), and so is their dot product.
 *
 * Layout: doubles, row-major, contiguous. H (nH x q x q), G (nG x m x q), h (nh x m) with nX in {1, B}; F (B x q).
 */
#include <math.h>
#include <stdint.h>
#include <float.h>
#include <stddef.h>

static double dot(const double *x, const double *y, int64_t q)
{   /* four partial sums: the additions of a short dot product overlap instead of waiting on each other */
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int64_t i = 0;
    for (; i + 4 <= q; i += 4) s0 += x[i] * y[i], s1 += x[i + 1] * y[i + 1], s2 += x[i + 2] * y[i + 2],
                                s3 += x[i + 3] * y[i + 3];
    for (; i < q; ++i) s0 += x[i] * y[i];
    return (s0 + s1) + (s2 + s3);
}

/* 1 when an input holds NaN, an infinity in H, F or G, or -inf in h (the caller then validates the inputs and
 * reports them), else 0. H (nH x q x q, ignored when identity != 0), F (B x q), G (nG x m x q), h (nh x m). */
int hocbf_qp_unclean(int64_t B, int64_t q, int64_t m, const double *H, int64_t nH, int identity, const double *F,
                     const double *G, int64_t nG, const double *h, int64_t nh)
{
    for (int64_t i = 0; i < (identity ? 0 : nH * q * q); ++i) if (!isfinite(H[i])) return 1;
    for (int64_t i = 0; i < B * q; ++i) if (!isfinite(F[i])) return 1;
    for (int64_t i = 0; i < nG * m * q; ++i) if (!isfinite(G[i])) return 1;
    for (int64_t i = 0; i < nh * m; ++i) if (isnan(h[i]) || h[i] == -INFINITY) return 1;
    return 0;
}

/* The final check of hocbf/qp/solve.py (_verified) for instance e: u is finite and every present row (h_i < +inf)
 * holds to g_i . u - h_i <= tol (||g_i|| (||u|| + ||F|| / max_j |H_jj|) + |h_i|) (identity != 0: max_j |H_jj| = 1).
 * Layout as hocbf_qp_unclean, u (B x q). */
static int verified_one(int64_t e, int64_t q, int64_t m, const double *H, int64_t nH, int identity, const double *F,
                        const double *G, int64_t nG, const double *h, int64_t nh, const double *u, double tol)
{
    const double *ue = u + e * q, *Fe = F + e * q, *Ge = G + (nG == 1 ? 0 : e * m * q);
    const double *he = h + (nh == 1 ? 0 : e * m), *He = identity ? NULL : H + (nH == 1 ? 0 : e * q * q);
    double hmax = identity ? 1.0 : 0.0;
    for (int64_t j = 0; j < (identity ? 0 : q); ++j) hmax = fmax(hmax, fabs(He[j * q + j]));
    int holds = 1;
    for (int64_t j = 0; j < q; ++j) holds = holds && isfinite(ue[j]);
    const double u_scale = sqrt(dot(ue, ue, q)) + sqrt(dot(Fe, Fe, q)) / hmax;
    for (int64_t i = 0; i < m && holds; ++i) {
        if (he[i] == INFINITY) continue;
        const double *g = Ge + i * q;
        holds = dot(g, ue, q) - he[i] <= tol * (sqrt(dot(g, g, q)) * u_scale + fabs(he[i]));
    }
    return holds;
}
