"""Robot models: description, nominal Pinocchio model, true MuJoCo model, inertial errors, bridge."""
