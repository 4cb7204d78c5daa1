"""The protocol version this side speaks, and those it accepts (docs/protocol.md, "Versions")."""

#: 3: a frame's maps travel as each view's non-zero box, compressed (hmcpso_dist.wire.map_codec).
#: 4: a frame may carry its 2D keypoints (``keypoints`` (n_cams, K, 3) float64) beside the maps.
#: 5: the body calibration's work travels too: ``task`` (master -> worker) and ``result`` (worker -> master),
#:    with a ``task`` id (hmcpso_dist.wire.calibration_messages).
PROTOCOL_VERSION = 5
SUPPORTED_VERSIONS: tuple[int, ...] = (5,)
