/* Fixed-step explicit solver used by the co-simulation interface. Knows nothing of the model. */
#ifndef SOLVER_H
#define SOLVER_H

#include <stddef.h>

/* dx = f(t, x); returns 0 on success, nonzero to abort the step. */
typedef int (*DerivativeFunction)(void *context, double t, const double *x, double *dx);

/* One classical fourth-order Runge-Kutta step of size h from (t, x), result in
 * x_new (n values each). work holds 5 n doubles. Returns 0, or the nonzero code
 * of the first failing derivative evaluation (x_new is then undefined). */
int rk4_step(DerivativeFunction f, void *context, double t, const double *x, double *x_new,
             size_t n, double h, double *work);

#endif
