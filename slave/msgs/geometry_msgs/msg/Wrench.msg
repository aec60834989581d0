# Force (N) and torque (N m).
Vector3 force
Vector3 torque
