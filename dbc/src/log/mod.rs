//! CAN log formats (to be written).
