"""The optional compiled kernel of analysis.vibration; everything else is in pyproject.toml.

``optional=True``: where no C++ compiler is at hand (or it lacks the GCC/Clang vector extensions
the kernel is written in) the install goes on without it and analysis.vibration does the same
passes in numpy (same results to float32 rounding).
"""
import sys

from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "analysis._kernels", ["analysis/_kernels.cpp"], language="c++", optional=True,
    include_dirs=["analysis/_vendor/pocketfft"],
    depends=["analysis/_vendor/pocketfft/pocketfft_hdronly.h"],
    # the analysis runs its own threads; a plan cache keeps the twiddles between blocks
    define_macros=[("POCKETFFT_NO_MULTITHREADING", None), ("POCKETFFT_CACHE_SIZE", "16")],
    extra_compile_args=["/O2", "/std:c++17"] if sys.platform == "win32" else ["-O3", "-std=c++17"])])
