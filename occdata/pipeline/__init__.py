"""Making a store's content: the task runner, the conversion loop, and label sets added to a store.

:mod:`.tasks` runs independent tasks (here, in worker processes, on dask); :mod:`.convert` is the one
conversion, driving a dataset's :class:`~.convert.Source` (the KITTI and Waymo converters differ only in theirs);
:mod:`.loop` is the conversion loop it and ``occdata labels`` share (plan, make a part, skip or fail,
publish, progress, commit), and :mod:`.empty_views` finds the samples it writes with no LiDAR point in view;
:mod:`.label_sets` adds a label set to a committed store.
"""
