"""python-control interop (optional dependency ``cloc-jax[control]``): conversions both ways.

Every object with a python-control counterpart converts to it, and back where the counterpart
holds enough to rebuild it:

=============================  =====================================  ======================
cloc_jax                       python-control                         back
=============================  =====================================  ======================
``LTI``                        ``StateSpace``                         ``from_control`` / ``as_lti``
``FrequencyResponse``,         ``FrequencyResponseData``              ``from_control`` (an
``FRDPlant``                                                          ``FRDPlant``)
``Loop`` (linear; a reset      ``StateSpace`` of its open loop,       (``make_loop`` of the
loop's base linear system      closed loop, sensitivity or            plant and controller)
with ``bls=True``)             controller (``which=``)
``ClosedLoop`` (linear)        ``StateSpace``, r to the 6 signals     --
``CgLp``, ``ResetElement``     ``StateSpace`` of the base linear      --
(``bls=True`` only)            system (python-control has no resets)
``SimulationResult``           ``TimeResponseData`` (t, y; inputs r)  --
=============================  =====================================  ======================

Delays: python-control's ``StateSpace`` has no input delay, so a block or loop with one
raises a ValueError unless ``pade=N`` asks for the order-``N`` Pade approximation
``control.pade(delay, N)`` in series (closed loops are closed after the approximation).
python-control systems carry no delay: ``from_control(sys, delay=tau)`` adds an input delay
(``LTI.delay``; for an FRD ``FRDPlant.delay``, its data then taken as the delay-free part). A loop
with an FRD plant converts only its controller (``which="controller"``); its data convert with
``to_control(loop.plant)``.
A ``ClosedLoop`` holds no delay either (its form leaves the plant's delay to the simulator):
for a delayed plant convert the ``Loop`` with ``which="closed", pade=N`` instead.
"""

from __future__ import annotations

import numpy as np

from ._frd import frd_from_control, require_state_space
from ._lti import LTI, FrequencyResponse, as_lti, feedback, series, ss, tf
from ._validate import check_finite, check_positive, check_scalar

__all__ = ["to_frd", "to_control", "from_control"]

_WHICH = ("open", "closed", "sensitivity", "controller")


def _control():
    try:
        import control
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("python-control is needed here: pip install 'cloc-jax[control]'") from exc
    return control


def to_frd(values, omega=None, *, name=None):
    """Complex responses at ``omega`` (rad/s) as ``control.FrequencyResponseData``.

    Parameters
    ----------
    values : array_like or FrequencyResponse
        Complex responses, one per frequency; or a :class:`cloc_jax.FrequencyResponse`
        (then ``omega`` comes from it; if given, it must be the same).
    omega : array_like, optional
        The frequencies in rad/s, 1-D, > 0 (required with an array of values).
    name : str, optional
        The system name python-control shows in legends (default: the response's own name,
        else ``"cloc_jax"``; python-control 0.10's ``bode_plot`` fails on an unnamed FRD).

    Returns
    -------
    control.FrequencyResponseData
        ``control.bode_plot(to_frd(...))`` draws it.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import numpy as np, cloc_jax as cj
    >>> w = np.logspace(0, 2, 5)
    >>> frd = cj.to_frd(cj.frequency_response(cj.integrator(), w), name="1/s")
    >>> frd.name, np.allclose(frd.complex, 1 / (1j * w))
    ('1/s', True)
    """
    control = _control()
    if isinstance(values, FrequencyResponse):
        if omega is not None and not np.array_equal(np.asarray(omega, float), np.asarray(values.omega)):
            raise ValueError("omega differs from the FrequencyResponse's own frequencies (leave it out)")
        name = values.name if name is None else name
        values, omega = values.complex, values.omega
    if omega is None:
        raise ValueError("omega (rad/s) is required with an array of values")
    values = np.asarray(values)
    omega = np.asarray(omega, dtype=float)
    check_positive("omega", omega, unit="rad/s")
    if values.shape != omega.shape or omega.ndim != 1:
        raise ValueError(f"values {values.shape} must match the 1-D omega {omega.shape}")
    if name is not None and not isinstance(name, str):
        raise TypeError(f"name must be a string, got {type(name).__name__}")
    return control.frd(values.astype(complex), omega, name="cloc_jax" if name is None else name)


def _pade_block(delay: float, order) -> LTI:
    control = _control()
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ValueError(f"pade must be a positive integer order, got {order!r}")
    num, den = control.pade(float(delay), int(order))
    return tf(num, den)


def _rational(sys: LTI, pade, what: str) -> LTI:
    """``sys`` without its input delay: the delay replaced by its Pade approximation, or an error."""
    delay = float(np.asarray(sys.delay))
    if delay == 0.0:
        return sys
    if pade is None:
        raise ValueError(f"{what} has an input delay of {delay:g} s and python-control's StateSpace has none; "
                         "pass pade=N for the order-N Pade approximation (control.pade)")
    return series(LTI(sys.A, sys.B, sys.C, sys.D, np.zeros(())), _pade_block(delay, pade))


def _state_space(sys: LTI, name, **labels):
    control = _control()
    kw = dict(labels)
    if name is not None:
        kw["name"] = name
    return control.ss(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D), **kw)


def _bls_required(what: str):
    return TypeError(f"{what} has a reset element, which python-control cannot represent; pass bls=True to "
                     "convert its base linear system (the reset element without resets), or use the library's "
                     "describing-function tools (open_loop_hosidf, stability_margins)")


def to_control(obj, *, which: str = "open", pade=None, bls: bool = False, name=None):
    """The python-control counterpart of a cloc_jax object (table in the module docstring).

    Parameters
    ----------
    obj : LTI, Loop, ClosedLoop, CgLp, ResetElement, FrequencyResponse or SimulationResult
        The object to convert (an :class:`~cloc_jax.FRDPlant` is a ``FrequencyResponse``: its
        data, delay included).
    which : {"open", "closed", "sensitivity", "controller"}
        For a :class:`~cloc_jax.Loop`: the open loop ``L = C P`` (default), the closed loop
        ``T = L / (1 + L)`` (reference to output), the sensitivity ``S = 1 / (1 + L)``
        (reference to error) or the controller ``C`` (``kp`` included).
    pade : int, optional
        Replace an input delay by its order-``pade`` Pade approximation; default None: a delay
        raises a ValueError.
    bls : bool
        Convert a reset element's base linear system (the element without resets); default
        False: a reset loop or element raises a TypeError.
    name : str, optional
        The python-control system name.

    Returns
    -------
    control.StateSpace, control.FrequencyResponseData or control.TimeResponseData

    Raises
    ------
    ValueError
        A delay without ``pade``, an unknown ``which``.
    TypeError
        A reset loop or element without ``bls=True``, or an object with no counterpart.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax as cj
    >>> loop = cj.make_loop(cj.tf([1.0], [1.0, 1.0, 0.0]), kp=2.0)
    >>> T = cj.to_control(loop, which="closed")
    >>> round(float(T.dcgain()), 12)
    1.0
    """
    from ._cglp import CgLp
    from ._closed_loop import SIGNALS, ClosedLoop
    from ._loop import Loop, linear_controller
    from ._reset_element import ResetElement, base_linear_system
    from ._simulate import SimulationResult

    control = _control()
    if which not in _WHICH:
        raise ValueError(f"which must be one of {_WHICH}, got {which!r}")
    if isinstance(obj, FrequencyResponse):
        return to_frd(obj, name=name)
    if isinstance(obj, LTI):
        return _state_space(_rational(as_lti(obj), pade, "the block"), name)
    if isinstance(obj, Loop):
        if obj.is_reset and not bls:
            raise _bls_required("the loop")
        ctrl = linear_controller(obj)
        if which == "controller":
            return _state_space(_rational(ctrl, pade, "the controller"), name)
        require_state_space(obj.plant, f"to_control(loop, which={which!r}) (only which='controller' converts a loop "
                                       "with an FRD plant; to_control(loop.plant) gives its data as an FRD)")
        L = _rational(series(ctrl, obj.plant), pade, "the loop (its plant)")
        if which == "open":
            return _state_space(L, name)
        sys = feedback(L, 1.0) if which == "closed" else feedback(1.0, L)
        return _state_space(sys, name)
    if isinstance(obj, ClosedLoop):
        if obj.reset_slice[1] > obj.reset_slice[0] and not bls:
            raise _bls_required("the closed loop")
        kw = {} if name is None else {"name": name}
        return control.ss(np.asarray(obj.A), np.asarray(obj.B).reshape(-1, 1), np.asarray(obj.C),
                          np.asarray(obj.D).reshape(-1, 1), inputs=["r"], outputs=list(SIGNALS), **kw)
    if isinstance(obj, (CgLp, ResetElement)):
        if not bls:
            raise _bls_required(f"the {type(obj).__name__}")
        sys = base_linear_system(obj) if isinstance(obj, ResetElement) else \
            series(base_linear_system(obj.reset_element), obj.lead)
        return _state_space(sys, name)
    if isinstance(obj, SimulationResult):
        kw = {} if name is None else {"sysname": name}
        return control.TimeResponseData(np.asarray(obj.t), np.asarray(obj.y), inputs=np.asarray(obj.r),
                                        output_labels=["y"], input_labels=["r"], **kw)
    raise TypeError(f"no python-control counterpart for {type(obj).__name__}; expected an LTI, Loop, ClosedLoop, "
                    "CgLp, ResetElement, FrequencyResponse or SimulationResult")


def from_control(sys, delay=0.0):
    """A python-control object as its cloc_jax counterpart.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or control.FrequencyResponseData
        SISO, continuous time.
    delay : float
        Input delay in seconds, >= 0 (default 0), added to ``sys`` (python-control systems carry
        none): the result is ``sys(s) e^{-s delay}``, held as :class:`~cloc_jax.LTI` holds its
        delay (``.delay``); for an FRD its data are the delay-free part.

    Returns
    -------
    LTI or FRDPlant
        An :class:`~cloc_jax.LTI` for a state-space or transfer-function system
        (:func:`cloc_jax.as_lti`); an :class:`~cloc_jax.FRDPlant` (a
        :class:`~cloc_jax.FrequencyResponse` that serves as a plant) at the FRD's frequencies,
        with its name.

    Raises
    ------
    TypeError
        Not a python-control system.
    ValueError
        MIMO or discrete time; ``delay`` negative or not finite; FRD data that
        :class:`~cloc_jax.FRDPlant` refuses (zeros, repeated frequencies).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import control, cloc_jax as cj
    >>> g = cj.from_control(control.tf([2.0], [1.0, 2.0]))
    >>> round(g.dcgain(), 12)
    1.0
    """
    control = _control()
    check_scalar("delay", delay)
    check_finite("delay", delay)
    if float(np.asarray(delay)) < 0:
        raise ValueError(f"delay must be >= 0 seconds (an input delay), got {float(np.asarray(delay))}")
    if isinstance(sys, control.FrequencyResponseData):
        return frd_from_control(sys, "sys", float(np.asarray(delay)))
    if isinstance(sys, (control.StateSpace, control.TransferFunction)):
        g = as_lti(sys)
        return g if float(np.asarray(delay)) == 0.0 else ss(g.A, g.B, g.C, g.D, delay)
    raise TypeError(f"from_control takes a python-control StateSpace, TransferFunction or FrequencyResponseData, "
                    f"got {type(sys).__name__}")
