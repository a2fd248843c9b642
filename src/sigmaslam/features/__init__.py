"""Feature extraction from scans: planar segments with their fit covariance and extents."""
