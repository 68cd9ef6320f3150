"""The open-loop policy baseline (the paper's pi0.5 row): a small ACT-style chunked-action policy trained on the
recorded demonstrations (`train`), its checkpoints (`checkpoint`), and trials executed without verification
(`run`). Heavy libraries (torch) load inside the functions that use them."""
