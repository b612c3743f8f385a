-- The mission's rules a trial's allocation broke when it was recorded (JSON array of rule
-- paths such as "constraints.tasks.debris.min_robots"); NULL when it broke none. Only an
-- external trial can break them: every suggestion satisfies the rules.
ALTER TABLE trials ADD COLUMN violations TEXT;
