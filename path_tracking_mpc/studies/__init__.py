"""Studies that drive the core and the stack: the in-process closed loop (``runner``), the
paper's experiments, the demo, the benchmark, calibration, sweeps, the fault matrix,
system identification and the excitation run.
"""
