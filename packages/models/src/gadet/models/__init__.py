"""The two-stage ground-aware detector (paper, sections 3.2 to 3.4) in PyTorch Lightning.

Where to start reading:

1. :mod:`gadet.models.transform`: :class:`~gadet.models.transform.TransformSettings`, every
   setting that shapes the network's input with its one default, and
   :class:`~gadet.models.transform.GroundAwareTransform`, raw points to the BEV input and the
   pruned anchors in torch;
2. :mod:`gadet.models.detector`: the detector in three lines (encoder, RPN, second stage) and
   its :class:`~gadet.models.detector.Detections`; then :mod:`~gadet.models.encoder`,
   :mod:`~gadet.models.rpn` and :mod:`~gadet.models.second_stage`, one per stage, each built
   from its record of :mod:`gadet.models.settings` (every setting of the network and the loader,
   with its one default);
3. :mod:`gadet.models.data`: the same input in numpy for training
   (:class:`~gadet.models.data.FrameEncoder`), the shard stream and the data module;
4. :mod:`gadet.models.lit` and :mod:`gadet.models.cli`: training, validation and the CLI;
   :mod:`gadet.models.export`: ``DetectorGraph(transform, detector)``, exported as one graph;
5. :mod:`gadet.models.twins`: the torch twins of the geometry steps the transform uses, each
   with its parity test.
"""
