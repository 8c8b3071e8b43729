//! Least-squares (Gaussian, orthogonal-distance) fits of geometric elements.
