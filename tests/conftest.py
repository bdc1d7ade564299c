"""``tests/`` on the path for the shared helpers (``_scripts``) of the tests in its subfolders,
which mirror the package (``tests/envs`` the tests of ``quadformation_env.envs``, ...)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
