//! Helpers for the cross-process integration tests in `tests/tests/`.
