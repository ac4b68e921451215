"""What several test files share: vehicles (``mavsim``), agents (``agentfleet``), a broker and a browser as real
processes, and a bare MAVLink socket (``rawmav``). Imported as ``tests.support.<module>``."""
