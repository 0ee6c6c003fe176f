#include "solver.h"

int rk4_step(DerivativeFunction f, void *context, double t, const double *x, double *x_new,
             size_t n, double h, double *work)
{
    double *k1 = work, *k2 = work + n, *k3 = work + 2 * n, *k4 = work + 3 * n, *xt = work + 4 * n;
    size_t i;
    int rc;

    if ((rc = f(context, t, x, k1)) != 0) return rc;
    for (i = 0; i < n; i++) xt[i] = x[i] + 0.5 * h * k1[i];
    if ((rc = f(context, t + 0.5 * h, xt, k2)) != 0) return rc;
    for (i = 0; i < n; i++) xt[i] = x[i] + 0.5 * h * k2[i];
    if ((rc = f(context, t + 0.5 * h, xt, k3)) != 0) return rc;
    for (i = 0; i < n; i++) xt[i] = x[i] + h * k3[i];
    if ((rc = f(context, t + h, xt, k4)) != 0) return rc;
    for (i = 0; i < n; i++) x_new[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return 0;
}
