"""Who may do what on the rig: one identity per process, its credentials, and the router's permissions."""
