"""Accuracy-cost studies: one scene (or the manufactured Poisson problem) run over every
combination of varied settings, each variant's error measured against a known answer.

spec (study files -> validated variants), runner (one variant's run and the resume rule),
measures (the error measures), problem (the manufactured problem as a variant), report
(study.csv, study.md, figures), command (`fpm-petsc study`).
"""
