"""The file formats the core and the converters both read or write: Waymo's protobuf messages
(:mod:`.waymo_protos`), TFRecord framing (:mod:`.tfrecord`), KITTI's calib and label_2 text
(:mod:`.kitti_files`), and the CRC-32C both the TFRecords and the store's chunks end in (:mod:`.crc32c`).

Nothing is imported here: ``import occdata.formats.tfrecord`` loads no protobuf.
"""
