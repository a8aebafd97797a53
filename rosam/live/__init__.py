"""Live operation on a serial UWB stream: device parsers, serial reader, recording, viewer."""
