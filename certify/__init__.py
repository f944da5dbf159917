"""Rigorous verification of flagged simulator steps (interval / multiprecision; no JAX)."""

from ._batch import (
    CHUNK_SIZE as CHUNK_SIZE,
)
from ._batch import (
    METHOD_NAMES as METHOD_NAMES,
)
from ._batch import (
    STATUS_NAMES as STATUS_NAMES,
)
from ._batch import (
    BatchResult as BatchResult,
)
from ._batch import (
    RecordBatch as RecordBatch,
)
from ._batch import (
    certify_batch as certify_batch,
)
from ._batch import (
    certify_chunk as certify_chunk,
)
from ._budget import (
    DEFAULT_TIME_BUDGET as DEFAULT_TIME_BUDGET,
)
from ._fast import (
    FastResult as FastResult,
)
from ._fast import (
    fast_pass as fast_pass,
)
from ._record import (
    FLAG_NAMES as FLAG_NAMES,
)
from ._record import (
    Flag as Flag,
)
from ._record import (
    StepRecord as StepRecord,
)
from ._stream import (
    StreamCertifier as StreamCertifier,
)
from ._stream import (
    StreamResult as StreamResult,
)
from ._verify import (
    CERTIFIED as CERTIFIED,
)
from ._verify import (
    REFUTED as REFUTED,
)
from ._verify import (
    UNDECIDED as UNDECIDED,
)
from ._verify import (
    Certificate as Certificate,
)
from ._verify import (
    Event as Event,
)
from ._verify import (
    verify_step as verify_step,
)
from ._verify import (
    verify_steps as verify_steps,
)
