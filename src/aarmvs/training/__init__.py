"""Training: options (``config``), data (``datasets``), the loop (``trainer``), torchrun sampler helpers
(``distributed``), learning-rate schedules (``schedule``) and depth-chunk gradient checkpointing
(``memory``). See ``docs/training.md``."""
