//! season (being built).
