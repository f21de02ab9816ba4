//! Runtime: sampling seeds from a trained model, factor by factor.
