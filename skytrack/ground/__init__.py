"""The ground layer: wire formats (Zenoh keys, frame header, payloads) and the Zenoh session.

Every other layer may import it; it imports nothing else of the project.
"""
