"""A real Pepper through libqi (NAOqi 2.5 tcp:// or 2.9 tcps://)."""
