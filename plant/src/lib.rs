//! The evsil plant.
