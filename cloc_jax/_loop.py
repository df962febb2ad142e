"""A unity-feedback loop with at most one reset element, and its open-loop HOSIDFs.

    r -> (+) e -> pre -> v -+-> [reset element] --(+)-> u_r -> post -> kp -> u -> plant -> y
          ^-                |   ^ resets when SF(v) crosses zero                           |
          |                 +-> [parallel] ---------^                                      |
          +------------------------------------------------------------------------------ y

A loop with ``reset=None`` is linear (e.g. the PID): the reset element is replaced by a
unit gain. ``shaping`` is the filter from ``v`` to the reset signal (``None``: reset at the
zero crossings of ``v`` itself). ``parallel`` is an optional linear branch from the reset
element's input to its output, ``u_r = R v + C_par v``: with ``pre`` and ``post`` this is the
generalized reset control structure (linear compensators in series and in parallel with the
reset element; Zhang, Kaczmarek, HosseinNia, arXiv:2412.13086; the parallel path ``C_par`` of the
TU Delft reset-control toolbox). Its states flow and are never reset.
"""

from __future__ import annotations

import dataclasses

import jax

from ._cglp import CgLp
from ._frd import FRDPlant, as_plant, check_frd_range
from ._hosidf import HosidfChain, chain_hosidf, chain_hosidf_unchecked, evaluate_hosidf
from ._lti import LTI, gain, named_lti, series
from ._lti import parallel as parallel_connection
from ._pytree import pytree_dataclass
from ._reset_element import ResetElement, base_linear_system
from ._validate import (as_float_array, check_finite, check_positive, check_scalar, check_type, is_concrete,
                        require_x64)

__all__ = ["Loop", "make_loop", "open_loop_hosidf", "open_loop_linear", "linear_controller"]


@pytree_dataclass
class Loop:
    """A unity-feedback loop (module docstring); build it with :func:`make_loop`.

    Attributes
    ----------
    plant : LTI or FRDPlant
        The plant (its input delay is part of it); an :class:`cloc_jax.FRDPlant` (frequency-response
        data) serves the frequency-domain analysis only (:mod:`cloc_jax._frd`).
    pre : LTI
        Linear blocks between the error and the reset element.
    reset : ResetElement or None
        The reset element; ``None`` for a linear loop.
    shaping : LTI or None
        Filter from the reset element's input to its reset signal; ``None``: the input itself.
    post : LTI
        Linear blocks after the reset element (before ``kp``).
    kp : jax.Array
        Loop gain.
    parallel : LTI or None
        Linear branch from the reset element's input ``v`` to its output, summed with it
        (``u_r = R v + C_par v``; never reset); ``None`` (default): no branch.
    """
    plant: LTI
    pre: LTI
    reset: ResetElement | None
    shaping: LTI | None
    post: LTI
    kp: jax.Array
    parallel: LTI | None = None

    @property
    def is_reset(self) -> bool:
        return self.reset is not None

    def replace(self, **changes) -> "Loop":
        return dataclasses.replace(self, **changes)

    def hosidf(self, omega, n: int = 1):
        """Open-loop n-th HOSIDF including the plant, complex128 (:func:`open_loop_hosidf`).

        Parameters
        ----------
        omega : array_like
            Input frequency in rad/s, > 0.
        n : int
            Harmonic number (static), >= 1.

        Returns
        -------
        jax.Array
            The shape of ``omega``.
        """
        return evaluate_hosidf("open_loop_hosidf", self.hosidf_chain(), omega, n, check_orbit=True)

    def hosidf_chain(self) -> HosidfChain:
        """The open loop as the HOSIDF formulas see it (:class:`cloc_jax._hosidf.HosidfChain`).

        The reset element's input is ``v = pre e``, its reset signal ``SF v``; the parallel
        branch (if any) adds ``C_par(j w)`` to the element's first harmonic; after it come
        ``post`` and the plant, with ``kp`` in front. A linear loop is its open-loop transfer
        function alone.
        """
        if not self.is_reset:
            if isinstance(self.plant, FRDPlant):  # data: the controller's response times the plant's
                return HosidfChain(None, None, None, (linear_controller(self), self.plant), None)
            return HosidfChain(None, None, None, (series(linear_controller(self), self.plant),), None)
        return HosidfChain(self.reset, self.shaping, self.pre, (self.post, self.plant), self.kp,
                           parallel=self.parallel)

    def __repr__(self) -> str:
        kind = "reset" if self.is_reset else "linear"
        par = "" if self.parallel is None else f", parallel states={self.parallel.n_states}"
        return f"Loop({kind}, kp={self.kp}, plant states={'FRD' if isinstance(self.plant, FRDPlant) else self.plant.n_states}{par})"


def make_loop(plant, *, pre=1.0, reset: ResetElement | None = None, shaping=None, post=1.0, kp=1.0,
              cglp: CgLp | None = None, parallel=None) -> Loop:
    """Assemble a :class:`Loop`.

    ``cglp=`` inserts a CgLp: its FORE as the reset element, its shaping filter, and its lead in
    front of ``post``. ``parallel=`` adds a linear branch in parallel with the reset element
    (with ``cglp=``: with its FORE, before the lead), the generalized structure of the module
    docstring.

    Parameters
    ----------
    plant : LTI or anything :func:`cloc_jax.as_lti` accepts (python-control systems included), or FRD
        The plant. Frequency-response data (an :class:`cloc_jax.FRDPlant`, a
        :class:`cloc_jax.FrequencyResponse`, a python-control ``FrequencyResponseData``) give an
        FRD plant, for the frequency-domain analysis only (the simulator needs state space).
    pre : LTI, optional
        Blocks from the error to the reset element (default 1).
    reset : ResetElement, optional
        The reset element; ``None`` (default) for a linear loop.
    shaping : LTI, optional
        Filter from the reset element's input to its reset signal (needs ``reset`` or ``cglp``).
    post : LTI, optional
        Blocks after the reset element (default 1).
    kp : float
        Loop gain (finite).
    cglp : CgLp, optional
        A CgLp instead of ``reset``/``shaping``.
    parallel : LTI or anything :func:`cloc_jax.as_lti` accepts, optional
        Linear branch from the reset element's input to its output (``u_r = R v + C_par v``;
        needs ``reset`` or ``cglp``; no input delay). An integrator is allowed (the loop, not
        the branch, must be stable).

    Returns
    -------
    Loop

    Raises
    ------
    ValueError
        ``parallel`` without a reset element, or with an input delay; see also the other
        arguments' conditions.
    """
    require_x64("make_loop")
    if cglp is not None:
        check_type("cglp", cglp, CgLp, "build it with cloc_jax.cglp")
        if reset is not None or shaping is not None:
            raise ValueError("give either cglp= or reset=/shaping=, not both")
        reset = cglp.reset_element
        shaping = cglp.shaping
        post = series(cglp.lead, named_lti("post", post))
    if shaping is not None and reset is None:
        raise ValueError("shaping= needs a reset element (reset= or cglp=)")
    if parallel is not None:
        if reset is None:
            raise ValueError("parallel= needs a reset element (reset= or cglp=): it is a branch around the reset "
                             "element; for a linear loop put the branch into the series blocks instead, e.g. "
                             "post=cloc_jax.parallel(1.0, C_par) * post")
        parallel = named_lti("parallel", parallel)
        delay = parallel.delay
        if is_concrete(delay) and float(delay) != 0.0:
            raise ValueError(f"parallel: must have no input delay (only the plant's input delay is supported), "
                             f"got {float(delay):g} s")
    if reset is not None:
        check_type("reset", reset, ResetElement, "e.g. cloc_jax.fore or cloc_jax.clegg; for a CgLp pass cglp=")
    check_scalar("kp", kp)
    check_finite("kp", kp)
    plant = as_plant(plant)
    return Loop(plant, named_lti("pre", pre), reset, None if shaping is None else named_lti("shaping", shaping),
                named_lti("post", post), as_float_array("kp", kp), parallel)


def linear_controller(loop: Loop) -> LTI:
    """The loop's controller with the reset element replaced by its BLS (``kp`` included).

    With a parallel branch the middle block is ``R_bl + C_par``.

    Parameters
    ----------
    loop : Loop

    Returns
    -------
    LTI
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    mid = base_linear_system(loop.reset) if loop.is_reset else gain(1.0)
    if loop.parallel is not None:
        mid = parallel_connection(mid, loop.parallel)
    return series(loop.pre, mid, loop.post, gain(loop.kp))


def open_loop_linear(loop: Loop, omega):
    """Open-loop response of the base linear system, ``C_bls(j omega) P(j omega)``.

    Parameters
    ----------
    loop : Loop
        The loop; its reset element is replaced by its base linear system.
    omega : array_like
        Frequency in rad/s, > 0.

    Returns
    -------
    jax.Array
        complex128, the shape of ``omega``.
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    check_positive("omega", omega, unit="rad/s")
    if isinstance(loop.plant, FRDPlant):
        check_frd_range("open_loop_linear", loop.plant, omega)
        return linear_controller(loop).frequency_response(omega).complex * loop.plant.frequency_response(omega).complex
    return series(linear_controller(loop), loop.plant).frequency_response(omega).complex


def open_loop_hosidf_unchecked(loop: Loop, omega, n: int = 1):
    """:func:`open_loop_hosidf` without input checks, traceable (``n`` a Python int)."""
    return chain_hosidf_unchecked(loop.hosidf_chain(), omega, n)


def open_loop_hosidf_compiled(loop: Loop, omega, n: int = 1):
    """:func:`open_loop_hosidf` without input checks: concrete loops through the program shared by
    every loop of the same structure (any ``n``, any number of frequencies), traced ones inline."""
    return chain_hosidf(loop.hosidf_chain(), omega, n)


def open_loop_hosidf(loop: Loop, omega, n: int = 1):
    """Open-loop n-th HOSIDF of the loop including the plant, at input frequency ``omega`` (rad/s).

    ``L_n(omega) = H_n(omega, angle SF) |pre(j w)| e^{j n angle pre(j w)} kp post(j n w) P(j n w)``:
    the linear parts after the reset element are evaluated at ``n omega``. For a linear loop
    ``L_1`` is the loop transfer function and higher harmonics are zero. The same as
    ``loop.hosidf(omega, n)``.

    Parameters
    ----------
    loop : Loop
    omega : array_like
        Input frequency in rad/s, > 0.
    n : int
        Harmonic number (static), >= 1.

    Returns
    -------
    jax.Array
        complex128, the shape of ``omega``.
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    return loop.hosidf(omega, n)
