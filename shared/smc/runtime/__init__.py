"""The two transports every service runs on (DESIGN.md, "One code path, two transports"):
a Zenoh bus with a (sped-up) wall clock, and an in-process bus with a seeded
discrete-event clock. Services see only `Bus` and `Clock` (bus.py)."""
