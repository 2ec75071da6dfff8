import os
import signal

import pytest
from hypothesis import settings

# CI (CI=true) replays the same hypothesis examples every run, so a red CI is reproducible;
# local runs keep exploring new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")

# A shell without job control starts a background job (`cmd &`, `nohup cmd &`) with SIGINT
# ignored, and Python then never raises KeyboardInterrupt, in this process or in the children
# it starts (an ignored signal stays ignored across exec). The Ctrl-C tests need Python's own
# handler: restore it, so the suite passes however it was launched.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def _torch_threads():
    import torch

    torch.set_num_threads(1)
    yield
