"""Evaluation: depth-map metrics (:mod:`.depth`), point-cloud accuracy/completeness and F-score
(:mod:`.pointcloud`), the DTU (:mod:`.dtu`) and Tanks and Temples (:mod:`.tanks`) protocols, and
reports (:mod:`.evaluate`: JSON, CSV, PNG plots, error-coloured PLY). The options of all of them are in
:mod:`.options`, which loads nothing heavy.
"""
