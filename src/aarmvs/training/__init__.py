"""Training: options (``options``), data (``datasets``), the loop (``trainer``), torchrun sampler helpers
(``sampler``), learning-rate schedules (``schedule``) and depth-chunk gradient checkpointing
(``memory``). See ``docs/training.md``."""
