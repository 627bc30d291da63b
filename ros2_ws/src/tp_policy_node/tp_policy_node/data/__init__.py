"""Datasets: file format, windows, normalizer, resampler, bag conversion."""
