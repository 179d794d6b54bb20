//! Fake backend (placeholder until the backbone lands).
