# node entry without ros__parameters
/**: {}
