"""Packaging: the ``revqom_plugin`` packages plus ``hypes_yaml/`` as the package ``revqom_plugin.hypes_yaml``.

Everything else (metadata, dependencies, entry points) is in pyproject.toml. Tools that
still call ``python setup.py develop`` use this file too.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["revqom_plugin", "revqom_plugin.*"]), "revqom_plugin.hypes_yaml"],
    package_dir={"revqom_plugin.hypes_yaml": "hypes_yaml"},
    package_data={"revqom_plugin.hypes_yaml": ["*.yaml", "synthetic/*.yaml"]},
)
