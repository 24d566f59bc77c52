"""What the app, the router and the console share to speak zenoh: configurations, credentials, access rules."""
