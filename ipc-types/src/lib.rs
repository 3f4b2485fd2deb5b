//! Messages and services (filled in by the three-process issue).
