"""The paper's Section V example, built on the library (the library never imports this wing).

- :mod:`~cloc_jax.paper.design`: the printed values (``PAPER``), the plant, and one builder of
  the printed CLOC, :func:`paper_cloc`, that takes every parameter as an override;
- :mod:`~cloc_jax.paper.tuned`: the tuned CLOC shipped with the package and its loader;
- :mod:`~cloc_jax.paper.objectives`, :mod:`~cloc_jax.paper.tuning`: the loop tuner on the example;
  :mod:`~cloc_jax.paper.starts`: where it starts (the printed CLOC, or made base-linear stable);
- :mod:`~cloc_jax.paper.pipeline`: ``reproduce``, the figures and the report, run as the
  stages of :mod:`~cloc_jax.paper.stages`; :mod:`~cloc_jax.paper.claims` checks the paper's
  claims against them and :mod:`~cloc_jax.paper.report` writes ``report.json`` / ``report.md``.
"""

from .design import BANDWIDTHS_HZ as BANDWIDTHS_HZ
from .design import PAPER as PAPER
from .design import mass_plant as mass_plant
from .design import paper_cglp as paper_cglp
from .design import paper_cloc as paper_cloc
from .design import paper_example as paper_example
from .design import printed_cloc_params as printed_cloc_params
from .pipeline import reproduce as reproduce
from .tuned import BUILTIN_TUNED as BUILTIN_TUNED
from .tuned import load_tuned as load_tuned
from .tuning import tune_paper_cloc as tune_paper_cloc
