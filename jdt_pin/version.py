"""The package version (also in ``pyproject.toml``), and the versions of the libraries behind a figure."""

from importlib import metadata

__version__ = "0.3.0"

#: The distributions whose versions decide a solve's figures (the optimiser, the dynamics, the kernels).
LIBRARIES = ("numpy", "scipy", "pin", "numba")


def library_versions() -> str:
    """The versions of jdt_pin and :data:`LIBRARIES`, e.g. ``"jdt_pin 0.3.0, numpy 2.4.6, scipy 1.17.1, ..."``.

    A benchmark prints them beside its figures, so that one measured with other libraries is not mistaken
    for a change of the code.
    """
    parts = [f"jdt_pin {__version__}"]
    for name in LIBRARIES:
        try:
            parts.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{name} (not installed)")
    return ", ".join(parts)
