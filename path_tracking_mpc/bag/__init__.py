"""rosbag2-compatible (Jazzy, MCAP storage) bag writing/reading without rosbag2.

See :mod:`.writer` (format decisions), :mod:`.schema` (``ros2msg`` text), :mod:`.qos` (QoS YAML),
:mod:`.reader`.  Importing this package does not import rclpy.
"""

from .reader import BagReader, RawMessage, TopicInfo, read_metadata, read_raw
from .schema import message_definition, type_description_hash
from .writer import BagWriter

__all__ = ["BagReader", "BagWriter", "RawMessage", "TopicInfo", "message_definition",
           "read_metadata", "read_raw", "type_description_hash"]
