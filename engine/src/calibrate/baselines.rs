//! Baselines, implemented from their published descriptions (see `shared/reference`).
