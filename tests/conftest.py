import os

# One BLAS/torch thread per test process: the suite runs on 2 cores, often with -n 2.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
