"""dapuzzo_nb: surface measurement and tracking of human body parts from multi-station images.

An open implementation of N. D'Apuzzo's 2003 ETH Zurich thesis. The sub-packages are the pipeline:
camera → calibration → imaging → matching → surface → compare → tracking, with acquisition, synth
(the synthetic lab), widgets, viz, batch and cli beside them.
"""

__version__ = "0.1.0"
