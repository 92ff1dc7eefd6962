"""Runnable case studies built on :mod:`hocbf` (the vehicle case study lives in :mod:`examples.vehicle`)."""
