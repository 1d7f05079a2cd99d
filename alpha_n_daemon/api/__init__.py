"""The local control API: HTTP + JSON on a Unix socket (docs/control-api.md).

- `paths`: where the socket lives (systemd's RuntimeDirectory=, or a per-user default);
- `listener`: binding it (mode 0660, a stale socket replaced, a live one refused);
- `schemas`: the JSON the API reads and writes;
- `server`: the aiohttp routes, served on the daemon's event loop;
- `client`: the CLI's synchronous client (`alpha-n status`, `submit`, `cancel`, ...).

No TCP listener: who may use the robot is who may open the socket (its file mode and the
service's group).
"""
