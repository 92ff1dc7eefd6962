/* Small dense QPs of any size, one instance at a time: a dual active-set method (Goldfarb and Idnani, 1983) with
 * a verified final active set, and the implicit KKT backward pass of hocbf/qp/kkt.py.
 *
 * Forward, per instance, in the whitened coordinates of hocbf/qp/_whiten.py (v = L^T u with H = L L^T, rows
 * w_k = L^{-1} g_k scaled to unit length, hn_k = h_k / ||w_k||), divided by the data scale
 * max(||v0||, max |hn_k|) as hocbf/qp/general.py does, so that every test is absolute in units of the problem:
 *
 *   start at the unconstrained minimiser v0 with no active row; while some usable row is violated by more than
 *   tol (1 + ||v||), take the most violated one, p, and raise its multiplier: the primal step moves v along
 *   -P n_p (P the projector onto the null space of the active rows) and the active multipliers along -R^{-1} E n_p
 *   (E an orthonormal basis of the active rows, N_A = E^T R); a step that would make an active multiplier negative
 *   stops there and drops that row. Rows are added only when independent of the active ones (||P n_p|| > tol).
 *   A dependent row whose multiplier direction is non-positive proves infeasibility: y = (-R^{-1} E n_p, 1) >= 0
 *   is a Farkas vector, accepted with the test of general.py (||Wn^T y|| / tol^(1/2) <= -hn . y, both for y
 *   summing to 1, and -hn . y > max(tol, eps^(1/2))^(1/2)).
 *
 * The point and multipliers of the final active set are then recomputed from the orthonormal basis (the active
 * rows hold to the rounding of the point's own scale; at a vertex the point is the basis part alone) and verified as general.py verifies its re-solve: every
 * usable row within tol (1 + ||v||), every multiplier >= -tol (1 + ||v|| + ||v - v0||), ||v|| <= 1 / tol, all
 * finite. Status 0 (verified optimum), 1 (infeasible, certificate accepted) or 2 (neither: the caller re-solves
 * the instance with the torch implementation). Rows that are zero after whitening or have h = +inf are absent; a
 * zero row with h < 0 makes the instance infeasible.
 *
 * Layout: doubles, row-major, contiguous. H (nH x q x q), G (nG x m x q), h (nh x m) with nX in {1, B}; F (B x q).
 * identity != 0 ignores H. Work: 2 * m * q + 4 * m + 2 * q * q + 8 * q doubles and q int64.
 * Outputs: u (B x q), lam (B x m), idx (B x q, int64, padded with 0), slot (B x q, uint8: the slot is real),
 * status (B, int64: 0, 1, 2), factor (nH x q x q: the lower Cholesky factor, identity when identity != 0),
 * pd (nH, uint8: H positive definite, the test of hocbf/qp/_linalg.py). Returns 0.
 */
#include <string.h>
/* dot, hocbf_qp_unclean and verified_one: qp_checks.c, built first into the same library */

/* x <- L^{-1} x (L lower triangular, q x q; dinv its inverse diagonal: a product per entry, not a division) */
static void solve_lower(const double *L, const double *dinv, double *x, int64_t q)
{
    for (int64_t i = 0; i < q; ++i) {
        double s = x[i];
        for (int64_t j = 0; j < i; ++j) s -= L[i * q + j] * x[j];
        x[i] = s * dinv[i];
    }
}

static void inverse_diagonal(const double *L, double *dinv, int64_t q)
{
    for (int64_t i = 0; i < q; ++i) dinv[i] = 1.0 / L[i * q + i];
}

/* x <- L^{-T} x */
static void solve_upper_t(const double *L, double *x, int64_t q)
{
    for (int64_t i = q - 1; i >= 0; --i) {
        double s = x[i];
        for (int64_t j = i + 1; j < q; ++j) s -= L[j * q + i] * x[j];
        x[i] = s / L[i * q + i];
    }
}

/* Cholesky factor of the symmetric part of H into L; 1 when positive definite (diag^2 > 1e-14 max |H_jj|) */
static int cholesky(const double *H, double *L, int64_t q)
{
    double scale = 0.0;
    for (int64_t j = 0; j < q; ++j) scale = fmax(scale, fabs(H[j * q + j]));
    int ok = 1;
    memset(L, 0, (size_t)(q * q) * sizeof(double));
    for (int64_t j = 0; j < q; ++j) {
        double d = H[j * q + j];
        for (int64_t k = 0; k < j; ++k) d -= L[j * q + k] * L[j * q + k];
        if (!(d > 1e-14 * scale) || !(d > 0.0)) { ok = 0; d = 1.0; }
        const double ljj = sqrt(d);
        L[j * q + j] = ljj;
        for (int64_t i = j + 1; i < q; ++i) {
            double s = 0.5 * (H[i * q + j] + H[j * q + i]);
            for (int64_t k = 0; k < j; ++k) s -= L[i * q + k] * L[j * q + k];
            L[i * q + j] = s / ljj;
        }
    }
    return ok;
}

typedef struct {            /* the active set: rows act[0..k), orthonormal basis E (k x q), N_A = E^T R */
    int64_t k, q;
    int64_t *act;
    double *E, *R;          /* E: q x q, R: q x q (row i, column j: e_i . n_j) */
} Active;

/* Orthogonalise n against the basis (Gram-Schmidt, twice): u (q) the residual, c (k) the coefficients */
static double residual(const Active *A, const double *n, double *u, double *c)
{
    const int64_t q = A->q;
    memcpy(u, n, (size_t)q * sizeof(double));
    for (int64_t i = 0; i < A->k; ++i) c[i] = 0.0;
    for (int pass = 0; pass < 2; ++pass)
        for (int64_t i = 0; i < A->k; ++i) {
            const double *e = A->E + i * q;
            const double s = dot(e, u, q);
            c[i] += s;
            for (int64_t j = 0; j < q; ++j) u[j] -= s * e[j];
        }
    return sqrt(dot(u, u, q));
}

/* Append row p with normal n (residual u of norm nu > 0, coefficients c) */
static void append(Active *A, int64_t p, const double *u, const double *c, double nu)
{
    const int64_t q = A->q, k = A->k;
    for (int64_t i = 0; i < k; ++i) A->R[i * q + k] = c[i];
    for (int64_t i = k + 1; i < q; ++i) A->R[i * q + k] = 0.0;
    A->R[k * q + k] = nu;
    for (int64_t j = 0; j < q; ++j) A->E[k * q + j] = u[j] / nu;
    A->act[k] = p;
    A->k = k + 1;
}

/* Drop the active slot s and rebuild the basis of the remaining rows (they stay independent) */
static void drop(Active *A, int64_t s, const double *Wn, double *u, double *c)
{
    const int64_t q = A->q, k = A->k;
    for (int64_t i = s; i + 1 < k; ++i) A->act[i] = A->act[i + 1];
    A->k = 0;
    for (int64_t i = 0; i + 1 < k; ++i) {
        const int64_t row = A->act[i];
        const double nu = residual(A, Wn + row * q, u, c);
        append(A, row, u, c, nu);
    }
}

/* r <- R^{-1} c (R upper triangular, the leading k x k block) */
static void back_substitute(const Active *A, const double *c, double *r)
{
    const int64_t q = A->q;
    for (int64_t i = A->k - 1; i >= 0; --i) {
        double s = c[i];
        for (int64_t j = i + 1; j < A->k; ++j) s -= A->R[i * q + j] * r[j];
        r[i] = s / A->R[i * q + i];
    }
}

/* The point onto its active rows (general.py: _onto_active), v = E^T a + N^T N v0: a the solution of R^T a = hn_A
 * over the active rows and the other rows that hold v with equality (|excess| <= tol (1 + ||v||)), N an orthonormal
 * basis of the rest of R^q (unit vectors orthogonalised against E). At a vertex (those rows span R^q) N is empty and
 * rows with h = 0 give v = 0 exactly; elsewhere the part of v0 kept lies along N itself, so the active rows hold it
 * to the rounding of its own size (v0 minus its part along E keeps a residue of the size of v0, as large as v
 * itself at a homogeneous point). v is replaced where the new point holds those rows at least as closely as v
 * does. The active set and its multipliers are unchanged (the other rows' multipliers are 0). Scratch u, c, r (q
 * each). */
static void onto_active(int64_t q, int64_t m, const double *v0, const double *Wn, const double *hn, const double *use,
                        double tol, Active *A, double *v, double *u, double *c, double *r)
{
    const int64_t k0 = A->k;
    if (k0 == q || k0 == 0) return;
    const double near = tol * (1.0 + sqrt(dot(v, v, q))), well = sqrt(DBL_EPSILON);
    for (int64_t k = 0; k < m && A->k < q; ++k) {
        if (use[k] == 0.0 || !(fabs(dot(Wn + k * q, v, q) - hn[k]) <= near)) continue;
        int member = 0;
        for (int64_t i = 0; i < k0; ++i) member |= A->act[i] == k;
        if (member) continue;
        const double nz = residual(A, Wn + k * q, u, c);
        if (nz > well) append(A, k, u, c, nz);
    }
    const int64_t rows = A->k;
    for (int64_t j = 0; j < q && A->k < q; ++j) {   /* N: the unit vectors off E, in turn */
        memset(r, 0, (size_t)q * sizeof(double));
        r[j] = 1.0;
        const double nz = residual(A, r, u, c);
        if (nz > well) append(A, -1, u, c, nz);
    }
    for (int64_t i = 0; i < rows; ++i) {             /* R^T a = hn_A */
        double s = hn[A->act[i]];
        for (int64_t j = 0; j < i; ++j) s -= A->R[j * q + i] * r[j];
        r[i] = s / A->R[i * q + i];
    }
    for (int64_t i = rows; i < A->k; ++i) r[i] = dot(A->E + i * q, v0, q);
    memset(u, 0, (size_t)q * sizeof(double));
    for (int64_t i = 0; i < A->k; ++i)
        for (int64_t j = 0; j < q; ++j) u[j] += r[i] * A->E[i * q + j];
    double res_u = 0.0, res_v = 0.0;
    for (int64_t i = 0; i < rows; ++i) {
        const double *w = Wn + A->act[i] * q;
        res_u = fmax(res_u, fabs(dot(w, u, q) - hn[A->act[i]]));
        res_v = fmax(res_v, fabs(dot(w, v, q) - hn[A->act[i]]));
    }
    int finite = 1;
    for (int64_t j = 0; j < q; ++j) finite = finite && isfinite(u[j]);
    if (finite && res_u <= res_v) memcpy(v, u, (size_t)q * sizeof(double));
    A->k = k0;                                       /* the basis beyond k0 is scratch from here on */
}

enum { OPTIMAL = 0, INFEASIBLE = 1, UNVERIFIED = 2 };

/* One instance in whitened, unit-scale coordinates: v0 (q), Wn (m x q), hn (m), use (m). Writes v (q), lam (m,
 * zero off the active set) and the active set; returns the status. */
static int dual_active_set(int64_t q, int64_t m, const double *v0, const double *Wn, const double *hn,
                           const double *use, double tol, int64_t max_steps, Active *A, double *v, double *lam,
                           double *u, double *c, double *r)
{
    const double eps = DBL_EPSILON;
    const double horizon = 1.0 / sqrt(tol), min_gap = sqrt(fmax(tol, sqrt(eps)));
    memcpy(v, v0, (size_t)q * sizeof(double));
    for (int64_t k = 0; k < m; ++k) lam[k] = 0.0;
    A->k = 0;
    int64_t steps = 0;
    for (;;) {
        const double thresh = tol * (1.0 + sqrt(dot(v, v, q)));
        int64_t p = -1;
        double worst = thresh;
        for (int64_t k = 0; k < m; ++k) {
            if (use[k] == 0.0) continue;
            const double s = dot(Wn + k * q, v, q) - hn[k];
            if (s > worst) worst = s, p = k;
        }
        if (p < 0) break;
        for (int64_t k = 0; k < A->k; ++k) if (A->act[k] == p) return UNVERIFIED;  /* an active row violated */
        const double *np = Wn + p * q;
        double lam_p = 0.0;
        for (;;) {                                  /* raise lam_p until row p holds */
            if (++steps > max_steps) return UNVERIFIED;
            const double nz = residual(A, np, u, c);
            back_substitute(A, c, r);
            const int independent = A->k < q && nz > tol;   /* q active rows span R^q: any other depends on them */
            double t2 = INFINITY;
            int64_t block = -1;
            for (int64_t i = 0; i < A->k; ++i)
                if (r[i] > 0.0) {
                    const double ti = lam[A->act[i]] / r[i];
                    if (ti < t2) t2 = ti, block = i;
                }
            const double sp = dot(np, v, q) - hn[p];
            if (!independent && block < 0) {        /* n_p = N_A r with r <= 0: y = (-r, 1) is a Farkas vector */
                double ysum = 1.0, gap = -hn[p];
                for (int64_t j = 0; j < q; ++j) u[j] = np[j];
                for (int64_t i = 0; i < A->k; ++i) {
                    const int64_t row = A->act[i];
                    ysum -= r[i], gap += r[i] * hn[row];
                    for (int64_t j = 0; j < q; ++j) u[j] -= r[i] * Wn[row * q + j];
                }
                const double wnorm = sqrt(dot(u, u, q)) / ysum;
                gap /= ysum;
                return (wnorm * horizon <= gap && gap > min_gap) ? INFEASIBLE : UNVERIFIED;
            }
            const double t1 = independent ? fmax(sp, 0.0) / (nz * nz) : INFINITY;
            const double t = fmin(t1, t2);
            if (!isfinite(t)) return UNVERIFIED;
            if (independent)
                for (int64_t j = 0; j < q; ++j) v[j] -= t * u[j];
            for (int64_t i = 0; i < A->k; ++i) lam[A->act[i]] -= t * r[i];
            lam_p += t;
            if (t1 <= t2) {                         /* full step: row p joins the active set */
                append(A, p, u, c, nz);
                lam[p] = lam_p;
                break;
            }
            lam[A->act[block]] = 0.0;               /* partial step: the blocking row leaves */
            drop(A, block, Wn, u, c);
        }
    }
    /* the point and multipliers of the final active set, from the basis: v = E^T a + (v0 off E), R^T a = hn_A,
     * R lam_A = E v0 - a */
    for (int64_t i = 0; i < A->k; ++i) {
        double s = hn[A->act[i]];
        for (int64_t j = 0; j < i; ++j) s -= A->R[j * q + i] * c[j];
        c[i] = s / A->R[i * q + i];                 /* a */
    }
    residual(A, v0, v, r);                          /* v = v0 off E, r = E v0 */
    if (A->k == q) memset(v, 0, (size_t)q * sizeof(double));   /* a vertex: nothing is off E (h_A = 0 gives v = 0) */
    for (int64_t i = 0; i < A->k; ++i) {
        for (int64_t j = 0; j < q; ++j) v[j] += c[i] * A->E[i * q + j];
        r[i] -= c[i];
    }
    back_substitute(A, r, c);
    for (int64_t k = 0; k < m; ++k) lam[k] = 0.0;
    for (int64_t i = 0; i < A->k; ++i) lam[A->act[i]] = c[i];
    onto_active(q, m, v0, Wn, hn, use, tol, A, v, u, c, r);
    /* verification, as general.py verifies its re-solve */
    const double vn = sqrt(dot(v, v, q));
    double moved = 0.0;
    for (int64_t j = 0; j < q; ++j) moved += (v[j] - v0[j]) * (v[j] - v0[j]);
    const double thresh = tol * (1.0 + vn), dtol = tol * (1.0 + vn + sqrt(moved));
    if (!(vn <= 1.0 / tol)) return UNVERIFIED;      /* also catches NaN */
    for (int64_t k = 0; k < m; ++k)
        if (use[k] != 0.0 && !(dot(Wn + k * q, v, q) - hn[k] <= thresh)) return UNVERIFIED;
    for (int64_t i = 0; i < A->k; ++i)
        if (!(lam[A->act[i]] >= -dtol)) return UNVERIFIED;
    return OPTIMAL;
}

int hocbf_general_solve(int64_t B, int64_t q, int64_t m, const double *H, int64_t nH, int identity, const double *F,
                        const double *G, int64_t nG, const double *h, int64_t nh, double tol, int64_t max_steps,
                        double *work, int64_t *iwork, double *u, double *lam, int64_t *idx, uint8_t *slot,
                        int64_t *status, double *factor, uint8_t *pd)
{
    double *Wn = work, *hn = Wn + m * q, *n = hn + m, *use = n + m, *lw = use + m;
    double *E = lw + m, *R = E + q * q, *v0 = R + q * q, *v = v0 + q, *tu = v + q, *tc = tu + q, *tr = tc + q;
    double *x = tr + q, *dinv = x + q, *T = dinv + q;
    Active A = {0, q, iwork, E, R};
    for (int64_t k = 0; k < nH; ++k) {
        double *L = factor + k * q * q;
        if (identity) {
            memset(L, 0, (size_t)(q * q) * sizeof(double));
            for (int64_t j = 0; j < q; ++j) L[j * q + j] = 1.0;
            pd[k] = 1;
        } else {
            pd[k] = (uint8_t)cholesky(H + k * q * q, L, q);
        }
    }
    for (int64_t e = 0; e < B; ++e) {
        const double *L = factor + (nH == 1 ? 0 : e * q * q);
        const double *Ge = G + (nG == 1 ? 0 : e * m * q), *he = h + (nh == 1 ? 0 : e * m);
        if (!identity && (e == 0 || nH != 1)) inverse_diagonal(L, dinv, q);
        for (int64_t j = 0; j < q; ++j) v0[j] = -F[e * q + j];
        if (!identity) solve_lower(L, dinv, v0, q);
        int zero_bad = 0;
        double scale = sqrt(dot(v0, v0, q));
        /* the rows L^{-1} g_k column by column (T is q x m), so that the loops over the rows vectorise */
        for (int64_t i = 0; i < q; ++i)
            for (int64_t k = 0; k < m; ++k) T[i * m + k] = Ge[k * q + i];
        if (!identity)
            for (int64_t i = 0; i < q; ++i) {
                double *Ti = T + i * m;
                for (int64_t j = 0; j < i; ++j) {
                    const double lij = L[i * q + j], *Tj = T + j * m;
                    for (int64_t k = 0; k < m; ++k) Ti[k] -= lij * Tj[k];
                }
                for (int64_t k = 0; k < m; ++k) Ti[k] *= dinv[i];
            }
        for (int64_t k = 0; k < m; ++k) n[k] = 0.0;
        for (int64_t i = 0; i < q; ++i)
            for (int64_t k = 0; k < m; ++k) n[k] += T[i * m + k] * T[i * m + k];
        for (int64_t k = 0; k < m; ++k) {
            double *w = Wn + k * q;
            for (int64_t i = 0; i < q; ++i) w[i] = T[i * m + k];
            n[k] = sqrt(n[k]);
            const int nonzero = n[k] > DBL_MIN;     /* each row is normalised by its own norm: only zero rows drop */
            use[k] = nonzero && isfinite(he[k]);
            if (!nonzero && he[k] < 0.0) zero_bad = 1;
            if (!nonzero) n[k] = 1.0;
            const double inv = use[k] != 0.0 ? 1.0 / n[k] : 0.0;
            for (int64_t j = 0; j < q; ++j) w[j] *= inv;
            hn[k] = use[k] != 0.0 ? he[k] / n[k] : 0.0;
            if (use[k] != 0.0) scale = fmax(scale, fabs(hn[k]));
        }
        const int no_data = !(scale > DBL_MIN);     /* v0 = 0 and every hn = 0: v = 0 is the exact solution */
        if (no_data) scale = 1.0;
        for (int64_t j = 0; j < q; ++j) v0[j] /= scale;
        for (int64_t k = 0; k < m; ++k) hn[k] /= scale;
        int st;
        A.k = 0;
        if (zero_bad) {
            st = INFEASIBLE;
        } else if (no_data) {
            st = OPTIMAL;
            memset(v, 0, (size_t)q * sizeof(double));
            for (int64_t k = 0; k < m; ++k) lw[k] = 0.0;
        } else {
            st = dual_active_set(q, m, v0, Wn, hn, use, tol, max_steps, &A, v, lw, tu, tc, tr);
        }
        if (st != OPTIMAL) {                         /* the unconstrained point, no active row */
            A.k = 0;
            memcpy(v, v0, (size_t)q * sizeof(double));
            for (int64_t k = 0; k < m; ++k) lw[k] = 0.0;
        }
        for (int64_t j = 0; j < q; ++j) x[j] = v[j] * scale;
        if (!identity) solve_upper_t(L, x, q);
        memcpy(u + e * q, x, (size_t)q * sizeof(double));
        double *lam_e = lam + e * m;
        for (int64_t k = 0; k < m; ++k) lam_e[k] = lw[k] * scale / n[k];
        for (int64_t i = 0; i < q; ++i) {
            idx[e * q + i] = i < A.k ? A.act[i] : 0;
            slot[e * q + i] = (uint8_t)(i < A.k);
        }
        status[e] = st;
    }
    return 0;
}

/* The fast path of hocbf/qp/solve.py for any number of controls (arguments as hocbf_general_solve): the input
 * check (hocbf_qp_unclean), the solve, then per instance the active rows (active, B x m, uint8) and the final check
 * (verified_one at check_tol, the solve's tol in every call but a test's): ok (B, uint8) marks the verified optima.
 * Returns -1 when an input is not clean (nothing is solved), -2 when an H is not positive definite, else the number
 * of instances that are not verified optima (proven infeasible, unverified by the kernel, or failing the check). */
int64_t hocbf_general_fast(int64_t B, int64_t q, int64_t m, const double *H, int64_t nH, int identity,
                           const double *F, const double *G, int64_t nG, const double *h, int64_t nh, double tol,
                           double check_tol, int64_t max_steps, double *work, int64_t *iwork, double *u, double *lam,
                           int64_t *idx, uint8_t *slot, int64_t *status, double *factor, uint8_t *pd,
                           uint8_t *active, uint8_t *ok)
{
    if (hocbf_qp_unclean(B, q, m, H, nH, identity, F, G, nG, h, nh)) return -1;
    hocbf_general_solve(B, q, m, H, nH, identity, F, G, nG, h, nh, tol, max_steps, work, iwork, u, lam, idx, slot,
                        status, factor, pd);
    for (int64_t k = 0; k < nH; ++k) if (!pd[k]) return -2;
    int64_t others = 0;
    for (int64_t e = 0; e < B; ++e) {
        uint8_t *a = active + e * m;
        memset(a, 0, (size_t)m);
        for (int64_t i = 0; i < q; ++i) if (slot[e * q + i]) a[idx[e * q + i]] = 1;
        ok[e] = status[e] == OPTIMAL && verified_one(e, q, m, H, nH, identity, F, G, nG, h, nh, u, check_tol);
        others += !ok[e];
    }
    return others;
}

/* Backward pass (kkt.py: kkt_backward) at active sets of at most ks slots: per-instance gradients of L with
 * respect to H, F, G, h given grad_u. factor (nH x q x q) lower Cholesky factors (identity != 0: H = I), G
 * (nG x m x q), u (B x q), lam (B x m), idx (B x ks), slot (B x ks), solved (B; 0 gives the instance no gradient),
 * grad_u (B x q); regularize > 0 adds it to the unit-diagonal Gram matrix of the active rows and refines twice.
 * Each instance works on its slots up to its last real one (the slots after it would add exact zeros). Work:
 * ks * q + 3 * ks * ks + 6 * ks + 3 * q + m doubles. Outputs gH (oH x q x q), gF (B x q), gG (oG x m x q), gh
 * (oh x m), with oX = B (per instance) or 1 (the sum over the batch, in instance order). */
int hocbf_general_backward(int64_t B, int64_t q, int64_t m, int64_t ks, const double *factor, int64_t nH,
                           int identity, const double *G, int64_t nG, const double *u, const double *lam,
                           const int64_t *idx, const uint8_t *slot, const uint8_t *solved, const double *grad_u,
                           double regularize, double *work, double *gH, double *gF, double *gG, double *gh,
                           int64_t oH, int64_t oG, int64_t oh)
{
    double *Ws = work, *K0 = Ws + ks * q, *K = K0 + ks * ks, *C = K + ks * ks, *rhs = C + ks * ks, *t = rhs + ks;
    double *live = t + ks, *sc = live + ks, *y = sc + ks, *dx = y + q, *p = dx + q, *dinv = p + ks, *cinv = dinv + q;
    double *gr = cinv + ks;                             /* grad_h of one instance */
    if (oH == 1) memset(gH, 0, (size_t)(q * q) * sizeof(double));
    if (oG == 1) memset(gG, 0, (size_t)(m * q) * sizeof(double));
    if (oh == 1) memset(gh, 0, (size_t)m * sizeof(double));
    for (int64_t e = 0; e < B; ++e) {
        const double *L = factor + (nH == 1 ? 0 : e * q * q);
        const double *Ge = G + (nG == 1 ? 0 : e * m * q);
        if (!identity && (e == 0 || nH != 1)) inverse_diagonal(L, dinv, q);   /* before the skip: once for a shared H */
        if (!solved[e]) {                               /* no gradient: zeros, nothing added to a sum */
            memset(gF + e * q, 0, (size_t)q * sizeof(double));
            if (oH != 1) memset(gH + e * q * q, 0, (size_t)(q * q) * sizeof(double));
            if (oG != 1) memset(gG + e * m * q, 0, (size_t)(m * q) * sizeof(double));
            if (oh != 1) memset(gh + e * m, 0, (size_t)m * sizeof(double));
            continue;
        }
        const int64_t *ie = idx + e * ks;
        const uint8_t *se = slot + e * ks;
        int64_t k = 0;
        for (int64_t i = 0; i < ks; ++i) if (se[i]) k = i + 1;
        memcpy(y, grad_u + e * q, (size_t)q * sizeof(double));
        if (!identity) solve_lower(L, dinv, y, q);
        for (int64_t i = 0; i < k; ++i) {
            double *w = Ws + i * q;
            memcpy(w, Ge + ie[i] * q, (size_t)q * sizeof(double));
            if (!identity) solve_lower(L, dinv, w, q);
            const double nw = sqrt(dot(w, w, q));
            live[i] = se[i] && nw > 0.0;
            sc[i] = live[i] != 0.0 ? nw : 1.0;
            const double inv = live[i] != 0.0 ? 1.0 / nw : 0.0;
            for (int64_t j = 0; j < q; ++j) w[j] *= inv;
        }
        for (int64_t i = 0; i < k; ++i) {
            for (int64_t j = 0; j < k; ++j) {
                double s = dot(Ws + i * q, Ws + j * q, q) + (i == j && live[i] == 0.0 ? 1.0 : 0.0);
                K0[i * k + j] = s;
                K[i * k + j] = s + (i == j ? regularize : 0.0);
            }
            rhs[i] = dot(Ws + i * q, y, q);
        }
        /* Cholesky of K into C (lower); K is positive definite (regularised, or independent unit rows) */
        for (int64_t j = 0; j < k; ++j) {
            double d = K[j * k + j];
            for (int64_t l = 0; l < j; ++l) d -= C[j * k + l] * C[j * k + l];
            const double cjj = sqrt(fmax(d, DBL_MIN));
            C[j * k + j] = cjj;
            cinv[j] = 1.0 / cjj;
            for (int64_t i = j + 1; i < k; ++i) {
                double s = K[i * k + j];
                for (int64_t l = 0; l < j; ++l) s -= C[i * k + l] * C[j * k + l];
                C[i * k + j] = s / cjj;
            }
            for (int64_t i = 0; i < j; ++i) C[i * k + j] = 0.0;
        }
        for (int64_t i = 0; i < k; ++i) t[i] = 0.0;
        const int rounds = regularize > 0.0 ? 3 : 1;
        for (int round = 0; round < rounds; ++round) {   /* t += K^{-1} (rhs - K0 t) */
            for (int64_t i = 0; i < k; ++i) {
                double s = rhs[i];
                for (int64_t j = 0; j < k; ++j) s -= K0[i * k + j] * t[j];
                p[i] = s;
            }
            solve_lower(C, cinv, p, k);
            solve_upper_t(C, p, k);
            for (int64_t i = 0; i < k; ++i) t[i] += p[i];
        }
        for (int64_t i = 0; i < k; ++i) t[i] *= live[i];
        for (int64_t j = 0; j < q; ++j) {
            double s = y[j];
            for (int64_t i = 0; i < k; ++i) s -= Ws[i * q + j] * t[i];
            dx[j] = -s;
        }
        if (!identity) solve_upper_t(L, dx, q);
        const double *ue = u + e * q, *lam_e = lam + e * m;
        for (int64_t r = 0; r < m; ++r) gr[r] = 0.0;
        for (int64_t i = 0; i < k; ++i) gr[ie[i]] += t[i] / sc[i];    /* grad_h = -dlam, dlam = -t / n */
        double *ghe = gh + (oh == 1 ? 0 : e * m), *gGe = gG + (oG == 1 ? 0 : e * m * q);
        double *gHe = gH + (oH == 1 ? 0 : e * q * q);
        for (int64_t r = 0; r < m; ++r) {               /* grad_G = dlam u^T + lam dx^T */
            if (oh == 1) ghe[r] += gr[r]; else ghe[r] = gr[r];
            for (int64_t j = 0; j < q; ++j) {
                const double g = -gr[r] * ue[j] + lam_e[r] * dx[j];
                if (oG == 1) gGe[r * q + j] += g; else gGe[r * q + j] = g;
            }
        }
        for (int64_t i = 0; i < q; ++i) {
            gF[e * q + i] = dx[i];
            for (int64_t j = 0; j < q; ++j) {
                const double g = 0.5 * (dx[i] * ue[j] + ue[i] * dx[j]);
                if (oH == 1) gHe[i * q + j] += g; else gHe[i * q + j] = g;
            }
        }
    }
    return 0;
}
