import os

# One BLAS/torch thread per test process: the machine has 2 cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")
