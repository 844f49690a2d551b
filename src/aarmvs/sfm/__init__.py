"""Structure from motion: calibrating a folder of photos into a scene (pycolmap)."""
