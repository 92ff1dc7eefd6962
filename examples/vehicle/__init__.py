"""Vision-based end-to-end driving with differentiable CBFs: the vehicle case study of the paper (Sec. V).

An application built on :mod:`hocbf`, :mod:`feasibility` and :mod:`perception`, by stage:

- :mod:`.constants` (units and bounds used everywhere) and :mod:`.model` (the bicycle model and its HOCBF rows);
- :mod:`.sim`: roads, scenarios, the batched closed-loop simulator, metrics, plots, recordings;
- :mod:`.expert`: the NMPC expert, the nominal LQR and the CBF-filtered controller;
- :mod:`.camera`: the synthetic front camera (geometry, appearance, scene, painter);
- :mod:`.data`: the expert dataset (configuration, generation, storage, loading);
- :mod:`.learn`: the vision policy, its training and the state estimator's;
- :mod:`.evaluation`: the closed-loop evaluation of the vision policy, figures, reports;
- :mod:`.feasibility_rows`: the feasibility analysis of the deployed obstacle row under the actuator bounds;
- :mod:`.cli`: the command line, ``python -m examples.vehicle <command>``.

Subpackages import each other only downwards (no import cycles); their ``__init__`` modules import nothing.
"""
