"""Orchestration: scenes, sweeps, storage, fitting, analysis (built on kernels/)."""
