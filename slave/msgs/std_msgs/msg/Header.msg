# Standard metadata of stamped data: a sequence number, a time stamp and a frame name.
uint32 seq
time stamp
string frame_id
