"""Closed-loop simulation: roads (:mod:`.road`), seeded scenarios (:mod:`.scenarios`), car polygons
(:mod:`.geometry`), the batched lockstep simulator (:mod:`.simulate`), the paper's metrics (:mod:`.metrics`),
plots (:mod:`.plots`), rerun recordings (:mod:`.recording`), results files (:mod:`.report`), worker processes
(:mod:`.pool`) and the ``simulate`` / ``report`` commands (:mod:`.commands`)."""
