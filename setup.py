"""The package list of the distribution (the rest of its metadata is in pyproject.toml).

The shipped robots and study configs stay in the repository's ``configs/`` folder; the
distribution carries them as the package data ``experiments/configs`` (found by
`experiments._shipped`), so that a non-editable install finds them by name.
"""

from setuptools import find_namespace_packages, setup

setup(
    packages=[
        *find_namespace_packages(include=["cdpr_jax*", "certify*", "experiments*"]),
        "experiments.configs",
        "experiments.configs.robots",
    ],
    package_dir={"experiments.configs": "configs"},
)
