"""Evaluation: metrics, report tables and figures (the critic map of ``train-critic
--preview`` lives in :mod:`.critic_map`, the merge of rollout shard parts in :mod:`.merge`)."""
