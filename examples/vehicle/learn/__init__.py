"""Learning from the expert: the multi-level vision policy (:mod:`.policy`), its training (:mod:`.train`, batches in
:mod:`.batches`), safe checkpoints (:mod:`.checkpoint`), the CNN state estimator's training (:mod:`.estimator`),
episode splits (:mod:`.splits`) and the ``train`` / ``train-estimator`` commands (:mod:`.commands`)."""
