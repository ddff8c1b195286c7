//! The evsil node shell.
