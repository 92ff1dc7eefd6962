"""Closed-loop evaluation of the vision policy: the camera-driven controller (:mod:`.vision`), the variants and their
metrics (:mod:`.evaluate`), the estimate's bias (:mod:`.bias`), figures (:mod:`.figures`), the results files
(:mod:`.report`) and the ``evaluate`` / ``demo`` / ``bias`` commands (:mod:`.commands`)."""
