"""Closed-loop control of the simulated hand with a learned dynamics model.

Model-predictive control (:mod:`smgraph.control.mpc`) with a gradient planner
(:mod:`~smgraph.control.gradient`) or the cross-entropy method
(:mod:`~smgraph.control.sampling`) over any trained smgraph model
(:mod:`~smgraph.control.dynamics`) or the true simulator
(:mod:`~smgraph.control.simulator`); baselines (:mod:`~smgraph.control.pid`,
:mod:`~smgraph.control.openloop`); reach and track tasks (:mod:`~smgraph.control.tasks`)
on simulated hands (:mod:`~smgraph.control.plant`), run and scored by
:mod:`~smgraph.control.episode`; ``python -m smgraph.control`` (:mod:`~smgraph.control.cli`).
See docs/control.md.
"""
