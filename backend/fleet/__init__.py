"""Past one machine: zenoh's router joining robots and consoles across hosts, and the console's view of them."""
