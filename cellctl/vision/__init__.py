"""Images: frames on the wire, patches, tray finding, depth filling, model inputs."""
