"""Every figure and markdown report of mowr_jax, one module per kind of report.

- ``plotting``: the one matplotlib setup (Agg backend, atomic PNG writes) and controller colours
  (from the controller registry);
- ``study_figures`` / ``study_summary``: figures and the markdown summary of a study result;
- ``tuning``: the convergence figure and the validation markdown of ``mowr-jax tune``;
- ``worst_case``: the files of ``mowr-jax worst-case``.

The paper's own figures stay in ``mowr_jax.paper.figures`` (they use ``plotting``). Importing
this package imports nothing heavy; each module loads matplotlib (and jax) only when it draws.
"""
