"""Starting and supervising processes: a service as a process over Zenoh (node), the router,
the multi-process launcher, the ground station and the secure profile."""
