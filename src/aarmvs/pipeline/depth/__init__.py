"""Depth stage: preparing the views of a scene and predicting a depth and confidence map per reference view."""
