"""The expert dataset: its format (:mod:`.schema`, :mod:`.labels`), what to generate (:mod:`.config`), expert-action
noise (:mod:`.dart`), one shard (:mod:`.shard`), where shards run (:mod:`.executors`), files (:mod:`.store`), the
card (:mod:`.card`), generation and resume (:mod:`.generate`), loading (:mod:`.loader`) and the ``generate``
command (:mod:`.commands`)."""
