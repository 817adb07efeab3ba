"""RGB-D frames and sequences for fitting (paper section III; issue 8 sections 1, 2 and 5).

- :mod:`.frame`: :class:`~.frame.Frame`, the lazy :class:`~.frame.FrameSequence`, and
  depth-to-colour registration.
- Readers and writers, one module per format: :mod:`.folder` (generic colour + 16-bit depth
  PNG folder), :mod:`.biwi` (Biwi Kinect Head Pose), :mod:`.facewarehouse_poses`
  (FaceWarehouse ``TrainingPose``), :mod:`.landmarks2d` (iBUG ``.pts``, CSV, femtools JSON).
- :mod:`.detect`: the optional dlib landmark detector (``pip install femtools[detect]``).
- :mod:`.manifest_checks`: ``femtools datasets check`` for Biwi and TrainingPose.

Submodules are imported on use; this package imports nothing heavy.
"""
