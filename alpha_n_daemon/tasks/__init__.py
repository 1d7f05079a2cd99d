"""The daemon's asyncio tasks: thin glue that reads channels, calls a library, writes
channels. Drivers are reached only through their DeviceWorker."""
