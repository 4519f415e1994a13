"""dapuzzo_nb: surface measurement and tracking of human body parts from multi-station images.

An open implementation of N. D'Apuzzo's 2003 ETH Zurich thesis. The sub-packages are the pipeline:
camera → calibration → imaging → matching → surface → compare → tracking, with acquisition, synth
(the synthetic lab), widgets, viz, batch and cli beside them.
"""

__version__ = "0.1.0"

# numba's cache knows no dependencies between modules: drop the cached kernels a changed helper module made stale
from dapuzzo_nb import kernel_cache as _kernel_cache  # noqa: E402

_kernel_cache.refresh_on_import()
