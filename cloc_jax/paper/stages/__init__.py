"""The stages of ``reproduce``, each a :class:`~cloc_jax.paper.context.Stage`: its computation, its
figures and its section of ``report.md``.

:data:`STAGES` is the run order: the tuned variant is built before the loop-level stages, so
they include it; ``section3`` reads the results of the two stages before it. :data:`SECTIONS`
is the order of ``report.md``: the loop's numbers (margins, then the simulations), its
stability, then the tuned design and the trade-offs between the tuning targets; the claims
table follows them.
"""

from __future__ import annotations

from .elements import APPROXIMATIONS, CGLP_CONCEPT, SECTION3
from .loop import CONTROLLERS, HBETA, MARGINS, OPENLOOP
from .time_domain import SENSITIVITY, SIN, STEP
from .tradeoffs import TRADEOFFS
from .tuned_cloc import TUNED, TUNED_FIGURE

__all__ = ["STAGES", "SECTIONS", "FIGURES"]

STAGES = (
    APPROXIMATIONS,
    CGLP_CONCEPT,
    SECTION3,
    TUNED,
    CONTROLLERS,
    OPENLOOP,
    MARGINS,
    HBETA,
    STEP,
    SENSITIVITY,
    SIN,
    TRADEOFFS,
    TUNED_FIGURE,
)

SECTIONS = (MARGINS, STEP, SENSITIVITY, SIN, HBETA, TUNED, TRADEOFFS)

#: Figure file stems and captions, in the paper's order.
FIGURES = {stem: caption for stage in STAGES for stem, caption in stage.figures.items()}
