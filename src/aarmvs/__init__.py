"""aarmvs: AA-RMVSNet multi-view stereo (ICCV 2021) in PyTorch."""

__version__ = "0.1.0"
