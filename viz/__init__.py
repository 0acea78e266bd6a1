"""viz: the game as Foxglove draws it (an observer like the recorder, never part of the lockstep).

* :mod:`viz.geometry`: pure numpy shapes (covariance ellipses, extruded polygons, glyphs);
* :mod:`viz.convert`: the game's messages -> Foxglove's own schemas (``foxglove.SceneUpdate``,
  ``FrameTransforms``, ``LocationFix``, ``Log``) and plottable JSON series;
* :mod:`viz.live`: a Foxglove WebSocket server fed from a bus (``python -m viz``) or a queue;
* :mod:`viz.address`: the ``--foxglove [HOST:]PORT`` flag's value;
* :mod:`viz.layout`: the Foxglove layout (``deploy/foxglove/layout.json``).
"""
