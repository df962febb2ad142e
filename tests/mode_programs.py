"""``mode_programs(fn)``: the loss of a :func:`cloc_jax.loop_objective_function`, its reverse-mode gradient
and its forward-mode Jacobian, each a function of ``(u, temperature)``, compiled once for every
temperature. The value is the forward program's primal (its aux), so central differences evaluate that
program and the value needs no program of its own."""

from __future__ import annotations

import jax


def mode_programs(fn):
    """``(loss, rev, fwd)`` of ``fn`` (each ``(u, T) -> array``)."""

    def total(u, T):
        return fn.objective.total(fn.values(u, T))

    def total_twice(u, T):
        tot = total(u, T)
        return tot, tot

    fwd_and_value = jax.jit(jax.jacfwd(total_twice, has_aux=True))
    rev = jax.jit(jax.grad(total))
    return (lambda u, T: fwd_and_value(u, T)[1]), rev, (lambda u, T: fwd_and_value(u, T)[0])
