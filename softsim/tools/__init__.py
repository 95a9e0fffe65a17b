"""The simulator's tools, each a ``python -m softsim.tools.NAME`` command: ``bench``
(throughput), ``bench_plot`` (throughput against the targets), ``convergence`` (settings
against a finer reference), ``realism`` (keypoint statistics against the SOFA data) and
``render`` (pictures of fingers and hands). The library (``softsim``) imports none of
them."""
