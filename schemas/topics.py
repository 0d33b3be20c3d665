"""Topic names, schema names and metadata records of Harpy logs: the one place they are spelled.

Input log (see PRODUCT.md):

========================  =====================================  ==============================
topic                     schema (encoding)                      what
========================  =====================================  ==============================
``/camera/video``         ``foxglove.CompressedVideo`` (protobuf) H.264/H.265 Annex B, 1 frame/msg
``/camera/image``         ``foxglove.CompressedImage`` (protobuf) JPEG/PNG stills
``/camera/calibration``   ``foxglove.CameraCalibration``          pinhole intrinsics
``/mavlink/<NAME>``       ``mavlink.<NAME>`` (json)               one channel per message type
``/truth/vehicles``       ``harpy.TruthVehicles`` (json)          simulator ground truth per frame
========================  =====================================  ==============================
"""

from __future__ import annotations

VIDEO = "/camera/video"
IMAGE = "/camera/image"
CALIBRATION = "/camera/calibration"
TRUTH = "/truth/vehicles"
MAVLINK_PREFIX = "/mavlink/"

SCHEMA_VIDEO = "foxglove.CompressedVideo"
SCHEMA_IMAGE = "foxglove.CompressedImage"
SCHEMA_CALIBRATION = "foxglove.CameraCalibration"
SCHEMA_ANNOTATIONS = "foxglove.ImageAnnotations"
SCHEMA_TRUTH = "harpy.TruthVehicles"
MAVLINK_SCHEMA_PREFIX = "mavlink."

#: The frame id written into every camera message.
CAMERA_FRAME_ID = "camera"

#: Pinned MCAP header ``library`` string: the same content gives the same bytes whatever
#: version of the mcap package wrote it (the default string embeds that version).
LIBRARY = "harpy"
#: MCAP header profile. Empty: these logs mix protobuf and JSON channels.
PROFILE = ""

#: Metadata record written by every producer of an input log: where the log came from.
META_SOURCE = "harpy.source"
#: Metadata record with the log format version and the flight clock origin.
META_LOG = "harpy.log"
#: Version of this log format; bump it when a topic or a field changes meaning.
LOG_FORMAT_VERSION = "1"

#: Topics whose schema is fixed: topic -> (schema name, message encoding).
FIXED_TOPICS: dict[str, tuple[str, str]] = {
    VIDEO: (SCHEMA_VIDEO, "protobuf"),
    IMAGE: (SCHEMA_IMAGE, "protobuf"),
    CALIBRATION: (SCHEMA_CALIBRATION, "protobuf"),
    TRUTH: (SCHEMA_TRUTH, "json"),
}


def mavlink_topic(message_name: str) -> str:
    """Topic of one MAVLink message type: ``mavlink_topic("ATTITUDE") == "/mavlink/ATTITUDE"``."""
    return MAVLINK_PREFIX + message_name


def mavlink_schema(message_name: str) -> str:
    """Schema name of one MAVLink message type: ``mavlink.ATTITUDE``."""
    return MAVLINK_SCHEMA_PREFIX + message_name


def expected_schema(topic: str) -> tuple[str, str] | None:
    """(schema name, message encoding) a topic must carry, or None for a topic Harpy does not know."""
    if topic in FIXED_TOPICS:
        return FIXED_TOPICS[topic]
    if topic.startswith(MAVLINK_PREFIX) and len(topic) > len(MAVLINK_PREFIX):
        return mavlink_schema(topic[len(MAVLINK_PREFIX):]), "json"
    return None
