"""Vision-based end-to-end driving with differentiable CBFs (the paper's vehicle case study).

Modules: :mod:`examples.vehicle.road` (reference paths and frames), :mod:`examples.vehicle.camera`
(synthetic front camera), and the simulator, expert and training modules.
"""
