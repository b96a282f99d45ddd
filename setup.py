"""Build of the one compiled extension, ``balance_harness.controllers._model_terms`` (the rest: pyproject).

It is compiled against the Pinocchio of the build environment (``pin``, pinned in ``pyproject.toml``'s
``build-system`` to the version of ``constraints.txt``) and links its ``libpinocchio_default``; at run time
``balance_harness.controllers.model_terms`` imports ``pinocchio`` first, which loads that library, and refuses
another Pinocchio version than the one it was built with.
"""

from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

from pybind11.setup_helpers import Pybind11Extension, build_ext
from setuptools import setup


def cmeel_prefix(package: str) -> Path:
    """The ``cmeel.prefix`` folder that the build environment's ``package`` wheel installed into.

    Found from the wheel's own metadata, not by importing it: in a venv that already has ``pin``, the
    venv's ``cmeel.pth`` leaks the venv's Pinocchio into the isolated build environment's ``sys.path``,
    while its metadata (and the build's ``cmeel-eigen``) are the build environment's.
    """
    try:
        prefix = Path(str(distribution(package).locate_file("cmeel.prefix")))
    except PackageNotFoundError as exc:
        raise RuntimeError(
            f"building balance_harness.controllers._model_terms needs {package}: not installed"
        ) from exc
    if not (prefix / "include").is_dir():
        raise RuntimeError(
            f"building balance_harness.controllers._model_terms: {package} has no headers in {prefix}"
        )
    return prefix


prefix, eigen = cmeel_prefix("pin"), cmeel_prefix("cmeel-eigen")
model_terms = Pybind11Extension(
    "balance_harness.controllers._model_terms",
    ["controllers/_model_terms.cpp"],
    include_dirs=[str(prefix / "include"), str(eigen / "include" / "eigen3")],
    library_dirs=[str(prefix / "lib")],
    libraries=["pinocchio_default", "boost_serialization"],
    # Pinocchio's joint variant needs Boost.MPL lists of 30 (its CMake target's definitions)
    define_macros=[
        ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
        ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
        ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
        ("NDEBUG", None),
    ],
    cxx_std=17,
)
setup(ext_modules=[model_terms], cmdclass={"build_ext": build_ext})
