"""The supervised robot link: the ur-rtde control client in a child process, an independent stop path
(dashboard `stop`) and a separate receive interface that confirms standstill."""
