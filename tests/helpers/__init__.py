"""Helpers of the tests that are not tests: ``ray_cluster`` (a real Ray cluster on loopback).
Imported by the tests as ``from helpers import ray_cluster`` (see ``tests/conftest.py``) and
by ``benchmarks/sweep.py`` by its path."""
