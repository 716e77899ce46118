//! l2d-ui: the operator console. The app state is plain data built from the agent's
//! events; drawing is a pure function of it; key handling maps keys to commands.
//! It never touches a model or a vehicle: it sends `Command`s and draws `Event`s.
