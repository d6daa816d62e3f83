"""One router per resource: structures, plans, exports, health."""
