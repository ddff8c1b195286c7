//! CAN transports (to be written).
