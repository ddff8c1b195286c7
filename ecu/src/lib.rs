//! The evsil VCU.
