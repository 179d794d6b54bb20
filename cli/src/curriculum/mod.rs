//! Curriculum bookkeeping (placeholder until its issue lands).
