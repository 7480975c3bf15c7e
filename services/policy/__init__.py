"""Policy service: runs episodes (untangling, inspection, tasks from demonstrations)."""
