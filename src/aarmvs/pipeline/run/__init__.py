"""The run: presets, and the orchestration of the stages from a scene to a fused, evaluated cloud."""
