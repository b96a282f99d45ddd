"""The build of the optional compiled extension ``balance_harness.controllers._model_terms``.

It is compiled against the Pinocchio of the build environment (``pin``, pinned in ``pyproject.toml``'s
``build-system`` to the version of ``constraints.txt``) and links its ``libpinocchio_default``; at run time
``balance_harness.controllers.model_terms`` imports ``pinocchio`` first, which loads that library, and uses
the extension only when it was built against the installed Pinocchio's version. Without it the project runs
the same Pinocchio calls through Pinocchio's Python bindings, slower per tick.

The extension is optional: ``BALANCE_HARNESS_NO_EXTENSION=1`` (any value but empty or ``0``) skips it, and
no compiler is needed; a build of it that fails (no compiler, a compile or link error) prints why and the
install goes on without it (pip shows a build's output with ``-v``).
"""

import os
import sys
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

from setuptools import setup

NAME = "balance_harness.controllers._model_terms"
#: the install switch: a value but empty or ``0`` skips the extension
NO_EXTENSION = os.environ.get("BALANCE_HARNESS_NO_EXTENSION", "").strip() not in ("", "0")


def cmeel_prefix(package: str) -> Path:
    """The ``cmeel.prefix`` folder that the build environment's ``package`` wheel installed into.

    Found from the wheel's own metadata, not by importing it: in a venv that already has ``pin``, the
    venv's ``cmeel.pth`` leaks the venv's Pinocchio into the isolated build environment's ``sys.path``,
    while its metadata (and the build's ``cmeel-eigen``) are the build environment's.
    """
    skip = "(BALANCE_HARNESS_NO_EXTENSION=1 installs without it)"
    try:
        prefix = Path(str(distribution(package).locate_file("cmeel.prefix")))
    except PackageNotFoundError as exc:
        raise RuntimeError(f"building {NAME} needs {package}: not installed {skip}") from exc
    if not (prefix / "include").is_dir():
        raise RuntimeError(f"building {NAME}: {package} has no headers in {prefix} {skip}")
    return prefix


def extension_build() -> tuple[list, dict]:
    """The extension, optional, and the ``build_ext`` command that says why when its build fails."""
    from pybind11.setup_helpers import Pybind11Extension, build_ext
    from setuptools.errors import BaseError, CCompilerError, CompileError  # BaseError: DistutilsError

    class OptionalBuildExt(build_ext):
        """``build_ext`` that reports a failed build of the optional extension (setuptools then skips it)."""

        def build_extension(self, ext: Pybind11Extension) -> None:
            """Build ``ext``; if that fails, say why and what the install does without it, and re-raise."""
            try:
                super().build_extension(ext)
            except (CCompilerError, CompileError, BaseError) as exc:
                print(
                    f"\nbalance-harness: building the optional extension {ext.name} failed ({exc}); the "
                    "project is installed without it and computes the model terms through Pinocchio's "
                    "Python bindings (slower per tick). Install a C++17 compiler and reinstall to build it, "
                    "or set BALANCE_HARNESS_NO_EXTENSION=1 not to try.\n",
                    file=sys.stderr,
                )
                raise  # optional: setuptools' build_ext goes on without it

    prefix, eigen = cmeel_prefix("pin"), cmeel_prefix("cmeel-eigen")
    model_terms = Pybind11Extension(
        NAME,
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
        optional=True,
    )
    return [model_terms], {"build_ext": OptionalBuildExt}


if NO_EXTENSION:
    print(f"balance-harness: BALANCE_HARNESS_NO_EXTENSION is set: {NAME} is not built", file=sys.stderr)
    setup()
else:
    ext_modules, cmdclass = extension_build()
    setup(ext_modules=ext_modules, cmdclass=cmdclass)
