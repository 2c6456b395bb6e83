"""Sweeps: study files, every run of a study on Dask, the study plots and the answer
tables of the shipped studies.
"""
