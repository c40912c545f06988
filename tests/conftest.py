import os

# Rendering through EGL on the CPU uses one llvmpipe thread per core by default; keep tests frugal.
os.environ.setdefault("LP_NUM_THREADS", "1")
