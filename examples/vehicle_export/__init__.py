"""The vehicle's safety filter deployed without Python: exported as a standalone C library and driven by ``main.c``.

``python -m examples.vehicle_export.generate --out out/vehicle_export`` writes the filter
(:func:`hocbf.export.export_c`) and the layer model's RK4 step (:func:`hocbf.backends.generate_c`), both from the
one definition in :mod:`examples.vehicle.model`; ``main.c`` closes the loop in C (commands: the generate module).
"""
