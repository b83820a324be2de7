"""Per-patch robust IRLS slip estimation (pure core modules plus the estimator node)."""
