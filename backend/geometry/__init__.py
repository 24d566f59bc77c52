"""Pure geometry: rigid transforms, the pinhole camera, viewing rays, pixel + depth <-> base point."""
