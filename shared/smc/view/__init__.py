"""The mission seen: `model.MissionView` (what the bus says, and the fields computed from
it) and `scene.Scene` (it drawn in Foxglove's well-known schemas), shared by the viewer
service (live) and the recorder (the log's Foxglove channels)."""
