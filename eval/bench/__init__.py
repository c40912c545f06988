"""Benchmarks, `lcdp bench KIND` (eval/bench/cli.py). Each prints a table and, last, one JSON line.

    sim.py      `lcdp bench sim TASK`: simulation real-time factor with and without the two cameras
    train.py    `lcdp bench train`: training samples/s, end-to-end images vs cached frozen embeddings
    policy.py   `lcdp bench policy`: policy step time, embedding ring buffer vs re-encoding the window
    gpu.py      `lcdp bench gpu`: on a CUDA machine, paper-preset training samples/s and the T_o = 92 replan latency
    push_t.py   `lcdp bench push-t`: a learning check, not a speed one: the push-T recipe trained and scored
"""

DEFAULT_TASK = "push-return"  # the task of `bench train` and `bench policy` unless --task says otherwise
