"""Hand trackers (frame -> hand box) and the patch crop around the box."""
