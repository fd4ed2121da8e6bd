from .paper import *  # noqa  (temporary during the move)
from .paper import _read_csv  # noqa
