"""rosbag2 folders (metadata.yaml v9 + one MCAP file, CDR), without ROS imports, in four parts:

- :mod:`~train_advisory.io.bag.metadata`: the type store for this project's messages,
  ``metadata.yaml``, the QoS a bag stores and the QoS it is replayed with;
- :mod:`~train_advisory.io.bag.writer`: the crash-safe writer (:class:`BagWriter`), the only
  place besides the salvage that writes MCAP (``tests/test_architecture.py`` checks it);
- :mod:`~train_advisory.io.bag.scan`: the sequential MCAP scanner (:class:`McapScan`) that stops
  cleanly at a truncated or damaged tail;
- :mod:`~train_advisory.io.bag.salvage`: :func:`reindex`, which makes an unfinished recording
  readable again.

What a recording leaves on disk at any moment (:class:`BagWriter`): the MCAP file holds complete
chunks up to the last flush (at least once a second, fsynced), and ``metadata.yaml`` (written at
the start, then atomically rewritten after every flush) counts exactly those messages. After a
SIGKILL or a power loss the MCAP file has no summary and no footer, which readers that seek to
the footer (rosbags, ``mcap``'s seeking reader) refuse; :func:`reindex` (``train-advisory
bag-reindex FOLDER``) scans the records in order, keeps every complete one, writes the MCAP file
again with its summary and rewrites ``metadata.yaml`` from what is there, like ``ros2 bag
reindex``. A write error (a full disk, a file-size limit) stops the recording: the MCAP file is cut
back to the last flush and closed with a footer when there is room for one, and
``metadata.yaml`` says what happened (``custom_data``).
"""

from train_advisory.io.bag.metadata import (
    MAX_PLAYBACK_DEPTH,
    STATE_KEY,
    TopicCount,
    mcap_file_of,
    metadata_text,
    offered_qos,
    recorded_qos,
    typestore,
)
from train_advisory.io.bag.salvage import ReindexReport, reindex
from train_advisory.io.bag.scan import McapChannel, McapMessage, McapScan, McapSchema
from train_advisory.io.bag.writer import BagWriteError, BagWriter

__all__ = [
    "MAX_PLAYBACK_DEPTH", "STATE_KEY", "BagWriteError", "BagWriter", "McapChannel", "McapMessage", "McapSchema",
    "McapScan", "ReindexReport", "TopicCount", "mcap_file_of", "metadata_text", "offered_qos", "recorded_qos",
    "reindex", "typestore",
]
