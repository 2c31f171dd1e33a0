"""One reader interface for recordings: ROS1 bags, rosbag2 folders, bare MCAP files, several
bag files of one drive, raw MAGNITY frame folders and GPX tracks.

``open_recording(paths)`` returns a :class:`~thermalbench.io.base.RecordingReader`; message
payloads are turned into arrays by :mod:`thermalbench.io.decode`. Nothing here knows about
datasets.
"""

from thermalbench.io.base import RawMessage, RecordingError, RecordingReader, TopicInfo, open_recording

__all__ = ["RawMessage", "RecordingError", "RecordingReader", "TopicInfo", "open_recording"]
