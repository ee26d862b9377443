"""doppler: diffusion options and an LTL option critic (DOPPLER, ICRA 2025)."""

__version__ = "0.1.0"
