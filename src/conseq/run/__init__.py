"""Training runs and studies: the typed config, the trainer, run directories (files, ownership,
storage on paths or URIs, pushing runs), the episode log and TensorBoard, the study's variants,
presets and executors.

Rule: builds on conseq.env and conseq.learn; writes the run directories that conseq.deploy and
conseq.analysis read, and imports neither.
"""
