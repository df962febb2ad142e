"""cloc_jax: analysis, simulation and gradient tuning of reset controllers (CLOC, CgLp) in JAX.

Enable float64 before use: ``jax.config.update("jax_enable_x64", True)``; the library warns
when it is off and never flips it for you.
"""

from ._version import __version__ as __version__

# LTI blocks: state-space systems, the shaping filter Q(s) and the complex-order target s^(alpha + j beta)
from ._complex_order import complex_order_phase as complex_order_phase
from ._complex_order import complex_order_response as complex_order_response
from ._expm import expm as expm
from ._lti import LTI as LTI
from ._lti import FrequencyResponse as FrequencyResponse
from ._frd import FRDPlant as FRDPlant
from ._lti import as_lti as as_lti
from ._lti import corners as corners
from ._lti import feedback as feedback
from ._lti import first_order as first_order
from ._lti import frequency_response as frequency_response
from ._lti import gain as gain
from ._lti import integrator as integrator
from ._lti import parallel as parallel
from ._lti import pi_block as pi_block
from ._lti import series as series
from ._lti import ss as ss
from ._lti import tf as tf
from ._lti import zpk as zpk
from ._shaping_filter import filter_corners as filter_corners
from ._shaping_filter import phase_slope as phase_slope
from ._shaping_filter import recursive_filter as recursive_filter
from ._shaping_filter import shaping_filter as shaping_filter

# reset elements: the FORE / Clegg integrator and the CgLp built from them
from ._cglp import CgLp as CgLp
from ._cglp import cglp as cglp
from ._cglp import cglp_hosidf as cglp_hosidf
from ._cglp import default_kappa as default_kappa
from ._cglp import reset_phase as reset_phase
from ._reset_element import ResetElement as ResetElement
from ._reset_element import base_linear_system as base_linear_system
from ._reset_element import clegg as clegg
from ._reset_element import fore as fore

# loops: a reset controller around a plant, its gain for a bandwidth, its closed-loop state space
from ._bandwidth import set_bandwidth as set_bandwidth
from ._bandwidth import set_bandwidths as set_bandwidths
from ._closed_loop import ClosedLoop as ClosedLoop
from ._closed_loop import closed_loop as closed_loop
from ._loop import Loop as Loop
from ._loop import linear_controller as linear_controller
from ._loop import make_loop as make_loop
from ._loop import open_loop_hosidf as open_loop_hosidf
from ._loop import open_loop_linear as open_loop_linear

# frequency-domain analysis: HOSIDFs, exact steady state, margins, stability, sweeps over devices
from ._closed_loop_hosidf import ClosedLoopHOSIDF as ClosedLoopHOSIDF
from ._closed_loop_hosidf import closed_loop_hosidf as closed_loop_hosidf
from ._closed_loop_hosidf import pseudo_sensitivity as pseudo_sensitivity
from ._hbeta import HBetaResult as HBetaResult
from ._hbeta import hbeta_curves as hbeta_curves
from ._hbeta import hbeta_test as hbeta_test
from ._hosidf import hosidf as hosidf
from ._margins import PhaseMargin as PhaseMargin
from ._margins import phase_margin as phase_margin
from ._margins import Margin as Margin
from ._margins import StabilityMargins as StabilityMargins
from ._margins import margin as margin
from ._margins import stability_margins as stability_margins
from ._nonlinearity import nonlinearity_measure as nonlinearity_measure
from ._sigma import ResetReliability as ResetReliability
from ._sigma import reset_reliability as reset_reliability
from ._sigma import reset_reliability_from_harmonics as reset_reliability_from_harmonics
from ._sigma import sigma_2 as sigma_2
from ._sigma import sigma_2_from_harmonics as sigma_2_from_harmonics
from ._lead_corner import lead_corner as lead_corner
from ._sharding import device_mesh as device_mesh
from ._sharding import sharded_map as sharded_map
from ._sharding import sweep_frequency_response as sweep_frequency_response
from ._sharding import sweep_hosidf as sweep_hosidf
from ._steady_state import steady_state_harmonics as steady_state_harmonics
from ._steady_state import steady_state_orbit as steady_state_orbit

# simulation: hard-reset time-domain runs, references, step and error metrics, sensitivity sweeps
from ._metrics import StepMetrics as StepMetrics
from ._metrics import iae as iae
from ._metrics import itae as itae
from ._metrics import l2_ratio as l2_ratio
from ._metrics import step_metrics as step_metrics
from ._references import Reference as Reference
from ._references import sampled as sampled
from ._references import sine as sine
from ._references import step as step
from ._reset_timing import Interpolated as Interpolated
from ._reset_timing import OnGrid as OnGrid
from ._reset_timing import Regularization as Regularization
from ._reset_timing import ResetTiming as ResetTiming
from ._reset_timing import Smoothed as Smoothed
from ._reset_timing import as_timing as as_timing
from ._simulate import SimArrays as SimArrays
from ._simulate import SimulationDivergedError as SimulationDivergedError
from ._simulate import SimulationResult as SimulationResult
from ._simulate import flow_bits as flow_bits
from ._simulate import simulate as simulate
from ._simulate import simulate_arrays as simulate_arrays
from ._simulate import simulate_batch as simulate_batch
from ._sweep import SweepResult as SweepResult
from ._sweep import TrackingResult as TrackingResult
from ._sweep import sensitivity_sweep as sensitivity_sweep
from ._sweep import tracking_error as tracking_error

# tuning: gradient descent on a CgLp's describing function or on a whole loop's objective
from ._tune_session import TuneInterrupted as TuneInterrupted
from ._tune_cglp import TuneResult as TuneResult
from ._tune_cglp import tune_cglp as tune_cglp
from ._tune_loop import LoopTuneInterrupted as LoopTuneInterrupted
from ._tune_loop import LoopTuneResult as LoopTuneResult
from ._tune_loop import tune_loop as tune_loop
from ._tune_objective import Anneal as Anneal
from ._tune_objective import LoopObjective as LoopObjective
from ._tune_objective import loop_objective_function as loop_objective_function
from ._tune_params import Param as Param
from ._tune_sim_terms import ChatterTerm as ChatterTerm
from ._tune_sim_terms import ResetWindowTerm as ResetWindowTerm
from ._tune_sim_terms import StepTerm as StepTerm
from ._tune_sim_terms import TrackingTerm as TrackingTerm
from ._tune_terms import DFTrackingTerm as DFTrackingTerm
from ._tune_terms import PhaseMarginTerm as PhaseMarginTerm
from ._tune_terms import PhaseSlopeTerm as PhaseSlopeTerm
from ._tune_terms import StabilityTerm as StabilityTerm
from ._tune_metrics import DFMetrics as DFMetrics
from ._tune_metrics import cglp_metrics as cglp_metrics
from ._tune_metrics import df_metrics as df_metrics

# interoperability with python-control
from ._interop import from_control as from_control
from ._interop import to_control as to_control
from ._interop import to_frd as to_frd

# the paper's Section V example (cloc_jax.paper): its design, tuning and end-to-end reproduction
from .paper import BUILTIN_TUNED as BUILTIN_TUNED
from .paper import PAPER as PAPER
from .paper import load_tuned as load_tuned
from .paper import mass_plant as mass_plant
from .paper import paper_cloc as paper_cloc
from .paper import paper_example as paper_example
from .paper import reproduce as reproduce
from .paper import tune_paper_cloc as tune_paper_cloc
