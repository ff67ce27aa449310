import signal
from pathlib import Path

import pytest

# A suite started in the background of a shell without job control (`cmd &` in a script)
# inherits SIGINT ignored, and so would every `mako` process the Ctrl-C tests interrupt:
# restore Python's handler so that the children start with the default disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

DATA = Path(__file__).parent / "data"


@pytest.fixture
def data_dir() -> Path:
    return DATA
