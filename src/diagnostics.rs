//! Diagnostics: renders the errors of every phase with file:line:col and the source line.
