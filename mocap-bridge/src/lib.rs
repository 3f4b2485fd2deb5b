//! Motion-capture bridge (filled in by the three-process issue).
