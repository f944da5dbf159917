"""experiments: YAML study configs -> sweeps -> results on disk -> reports; the `cdpr-mc` CLI.

Importing this package does not import JAX; running a study does.
"""

from ._config import Built as Built
from ._config import ConfigError as ConfigError
from ._config import ConfigIssue as ConfigIssue
from ._config import build as build
from ._config import load_config as load_config
from ._estimate import Estimate as Estimate
from ._estimate import ResourceError as ResourceError
from ._lock import LockedError as LockedError
from ._points import SweepPoint as SweepPoint
from ._points import expand_sweep as expand_sweep
from ._probe import estimate as estimate
from ._report import make_report as make_report
from ._run import AllSamplesLost as AllSamplesLost
from ._run import certify_folder as certify_folder
from ._run import run_study as run_study
from ._safety import FolderError as FolderError
from ._schema import StudyConfig as StudyConfig
from ._shipped import robot_path as robot_path
from ._store import Results as Results
from ._store import load as load
from ._sweep import StaleSweepError as StaleSweepError
from ._sweep import run_sweep as run_sweep
