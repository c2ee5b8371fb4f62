"""The cell controller: the FSM of Algorithm 1, its device proxies and its safety checks."""
