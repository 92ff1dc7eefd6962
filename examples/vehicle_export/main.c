/* The vehicle passes an obstacle disk with its exported safety filter, in plain C (no Python at run time).
 *
 * Plant: the layer model (s, d, mu, v, delta) of examples/vehicle/model.py, stepped by its generated RK4
 * (vehicle_rk4.c); controller: a lane-keeping reference filtered by vehicle_filter_step (vehicle_filter.c),
 * the obstacle disk and the two lane rows with actuator bounds. Build and run: see generate.py.
 */
#include <math.h>
#include <stdio.h>

#include "vehicle_filter.h"
#include "vehicle_rk4.h"

#define STEPS 150          /* 15 s at 10 Hz */
#define SPEED_REF 6.0      /* reference speed (m/s) */
#define OBSTACLE_S 40.0    /* disk centre along the road (m) */
#define OBSTACLE_D 6.0     /* disk centre across the road (m): an obstacle at d = 1 m, pushed out by 5 m */
#define DISK_RADIUS 7.9    /* radius of the disk the filter keeps the car out of (m) */
#define PENALTY 1.0        /* dCBF penalties p1 = p2 of the disk row (1/s) */

int main(void)
{
    double x[VEHICLE_FILTER_N_STATES] = {0.0, 0.0, 0.0, SPEED_REF, 0.0};   /* s, d, mu, v, delta */
    const double params[VEHICLE_FILTER_N_PARAMS] = {0.0, OBSTACLE_S, OBSTACLE_D, PENALTY, PENALTY};
    const double kappa = params[0];                                        /* straight road (1/m) */
    double clearance = 1e300;
    int counts[3] = {0, 0, 0}, k, i;

    printf("%5s %7s %7s %6s %7s %7s  %s\n", "t (s)", "s (m)", "d (m)", "v", "a", "omega", "status");
    for (k = 0; k < STEPS; ++k) {
        const double u_ref[VEHICLE_FILTER_N_CONTROLS] = {
            1.0 * (SPEED_REF - x[3]),                          /* a: track the speed (m/s^2) */
            -(0.5 * x[1] + 1.5 * x[2] + 1.0 * x[4]),           /* omega: back to the lane centre (rad/s) */
        };
        double u[VEHICLE_FILTER_N_CONTROLS], margins[VEHICLE_FILTER_N_ROWS], x_next[VEHICLE_FILTER_N_STATES];
        const casadi_real *arg[vehicle_rk4_SZ_ARG] = {x, u, &kappa};
        casadi_real *res[vehicle_rk4_SZ_RES] = {x_next};
        casadi_int iw[vehicle_rk4_SZ_IW + 1];
        casadi_real w[vehicle_rk4_SZ_W + 1];
        int status;

        if (vehicle_filter_step(x, u_ref, params, u, &status, margins) != 0) {
            printf("no safe control at t = %.1f s (status %s): brake\n", 0.1 * k, vehicle_filter_status_name(status));
            return 1;
        }
        counts[status == VEHICLE_FILTER_OPTIMAL ? 0 : status == VEHICLE_FILTER_RELAXED ? 1 : 2] += 1;
        clearance = fmin(clearance, hypot(x[0] - OBSTACLE_S, x[1] - OBSTACLE_D) - DISK_RADIUS);
        if (k % 10 == 0) {
            printf("%5.1f %7.2f %7.3f %6.2f %7.3f %7.3f  %s\n", 0.1 * k, x[0], x[1], x[3], u[0], u[1],
                   vehicle_filter_status_name(status));
        }
        vehicle_rk4(arg, res, iw, w, 0);
        for (i = 0; i < VEHICLE_FILTER_N_STATES; ++i) {
            x[i] = x_next[i];
        }
    }
    printf("%d steps: %d optimal, %d relaxed, %d infeasible; least clearance to the disk %.3f m; final s = %.2f m\n",
           STEPS, counts[0], counts[1], counts[2], clearance, x[0]);
    return 0;
}
