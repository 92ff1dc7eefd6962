"""Controllers with privileged (ground-truth) states: the NMPC expert (:mod:`.nmpc`, as a batched controller in
:mod:`.nmpc_expert`), the nominal lane-following LQR (:mod:`.lqr`) and the CBF-QP safety filter on top of it
(:mod:`.filtered`)."""
