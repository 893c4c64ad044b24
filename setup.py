"""Shim for tools that still call setup.py (e.g. `python setup.py develop`); see pyproject.toml."""

from setuptools import setup

setup()
