"""The optional compiled kernel of analysis.vibration; everything else is in pyproject.toml.

``optional=True``: where no C compiler is at hand the install goes on without it and
analysis.vibration does the same passes in numpy (same results to float32 rounding).
"""
import sys

from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "analysis._kernels", ["analysis/_kernels.c"], optional=True,
    extra_compile_args=[] if sys.platform == "win32" else ["-O3"])])
