"""Packaging beyond pyproject.toml: ``robots/`` and ``calib/`` stay at the top of the checkout and
also ship inside the wheel as ``vinejax/_robots`` and ``vinejax/_calib`` (``vinejax.paths`` looks
there first, then in the checkout)."""

from setuptools import find_packages, setup

#: Installed package name → folder of the checkout it is built from.
DATA_PACKAGES = {"vinejax._robots": "robots", "vinejax._calib": "calib"}

setup(
    packages=find_packages(include=["vinejax", "vinejax.*"]) + list(DATA_PACKAGES),
    package_dir=DATA_PACKAGES,
    package_data={"vinejax": ["data/*", "py.typed"], **{name: ["**/*"] for name in DATA_PACKAGES}},
)
