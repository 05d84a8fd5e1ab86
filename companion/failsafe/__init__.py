"""On-board failsafe cores (pure): [P4] emergency hover and crash landing, [P3] relaxed hover after propeller loss."""
