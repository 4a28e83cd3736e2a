"""rosbag2-compatible (Jazzy, MCAP storage) bag writing/reading without rosbag2.

See :mod:`.writer` (format decisions), :mod:`.schema` (``ros2msg`` text), :mod:`.qos` (QoS YAML),
:mod:`.reader`, :mod:`.mcapfile` (the checks on read: chunk, summary and data CRCs), :mod:`.verify`
(what the commands check before reading), :mod:`.recover`.  Importing this package does not import rclpy.
"""

from .errors import BagCorruptError, BagError, NoMessagesError, Problem
from .reader import BagCheck, BagReader, RawMessage, TopicInfo, check_bag, read_metadata, read_raw
from .schema import message_definition, type_description_hash
from .writer import BagWriter

__all__ = ["BagCheck", "BagCorruptError", "BagError", "BagReader", "BagWriter", "NoMessagesError",
           "Problem", "RawMessage", "TopicInfo", "check_bag", "message_definition", "read_metadata",
           "read_raw", "type_description_hash"]
