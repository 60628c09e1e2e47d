from ambopt import _core
