//! Helpers for the system tests (filled in by the three-process issue).
